"""A PyTorch DataLoader over a built scene or a corpus (docs/api.md, "Datasets for PyTorch").

    simgen build --scenes 2 --rooms 1 --frames 30 --out corpus/
    python examples/dataloader.py corpus/ [--batch-size 4] [--workers 2]

prints the dataset, the first batch's fields and shapes, and the frames it went through.
"""

from __future__ import annotations

import argparse

import torch
from torch.utils.data import DataLoader

from simgen.io.torch_datasets import FrameDataset


def describe(batch: dict) -> str:
    """One line per field of a collated batch: its shape and dtype, or its values."""
    lines = []
    for name, value in batch.items():
        shown = f"{tuple(value.shape)} {value.dtype}" if isinstance(value, torch.Tensor) else value
        lines.append(f"  {name:<10} {shown}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", help="a built scene folder or a corpus folder")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)

    dataset = FrameDataset(args.folder, rgb="float")
    loader = DataLoader(dataset, batch_size=args.batch_size, num_workers=args.workers)
    print(dataset)
    frames = 0
    for k, batch in enumerate(loader):
        if k == 0:
            print("first batch:\n" + describe(batch))
        frames += len(batch["index"])
    print(f"{frames} frames in {len(loader)} batches")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
