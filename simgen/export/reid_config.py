"""The options of `simgen reid` (ReidExportConfig, checked by simgen.options) and their
documented bounds; the export seed's check."""

from __future__ import annotations

from dataclasses import dataclass

from simgen.errors import UserError
from simgen.export.reid_crops import CROP_MARGIN, sequence_number
from simgen.limits import BUILD_LIMITS, SEED_MAX
from simgen.options import OptionError, option

FORMATS = ("simgen", "market")

# Documented bounds of the export's numbers (also in --help and docs/reid.md).
SEED_RANGE = (0, SEED_MAX)
MAX_MIN_PIXELS = BUILD_LIMITS["width"][1] * BUILD_LIMITS["height"][1]  # the largest image
MAX_FRAME_STEP = BUILD_LIMITS["frames"][1]  # the longest sequence
MAX_TRIPLETS_PER_ANCHOR = 100
MAX_QUERY_SEQUENCES = 100  # seq_00 ... seq_99


@dataclass(frozen=True)
class ReidExportConfig:
    """Every knob of the export; the resolved values are recorded in meta.json.

    Validated by simgen.options (`load_options`, `check_options`): on the command line the fields
    are the flags named below (simgen.cli.reid.config_from_args), in the bench suites the keys of
    [reid]; `export_reid` checks one built in Python."""

    margin: float = option(CROP_MARGIN, range=(0.0, 2.0), flag="--margin",
                           help="padding per side, fraction of the mask box's width / height")
    min_pixels: int = option(400, range=(1, MAX_MIN_PIXELS), flag="--min-pixels",
                             help="fewer visible instance pixels than this: no crop")
    # Fraction of the instance's projected 3-D box (world AABB) that lies outside the image;
    # above this the instance is cut off by the image border and gives no crop.
    max_border_cut: float = option(0.25, range=(0.0, 1.0), flag="--max-border-cut",
                                   help="largest fraction of the projected 3-D box outside the "
                                        "image")
    frame_step: int = option(5, range=(1, MAX_FRAME_STEP), flag="--frame-step",
                             help="use frames 0, n, 2n, ... of each sequence")
    test_fraction: float = option(0.5, range=(0.0, 1.0), flag="--test-fraction",
                                  help="share of each class's instances that become test "
                                       "identities: 1 tests every one (an evaluation set), 0 "
                                       "trains on every one")
    query_sequences: tuple[str, ...] = option(("seq_01",), length=(1, MAX_QUERY_SEQUENCES),
                                              flag="--query-seq",
                                              help="test crops from these sequences are queries")
    mask_depth: bool = option(False, flag="--mask-depth",
                              help="zero depth pixels outside the instance mask (0 = no reading)")
    write_masks: bool = option(True, flag="--no-masks",
                               help="also write {stem}_mask.png (8-bit, 255 = instance)")
    triplets_per_anchor: int = option(1, range=(0, MAX_TRIPLETS_PER_ANCHOR),
                                      flag="--triplets-per-anchor", help="triplets per train crop")
    market: bool = option(False, flag="--format",
                          help="also write the colour crops in Market-1501's layout (.jpg)")

    def check(self) -> None:
        for name in self.query_sequences:
            try:
                sequence_number(name)
            except UserError as exc:
                raise OptionError("query_sequences", str(exc)) from None


def check_seed(seed: object, name: str = "seed") -> int:
    """The export seed, an integer in SEED_RANGE (UserError naming `name` otherwise)."""
    lo, hi = SEED_RANGE
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise UserError(f"{name}: expected an integer {lo}..{hi}, got {seed!r}")
    if not lo <= seed <= hi:
        raise UserError(f"{name}: {seed} is outside {lo}..{hi}")
    return seed

