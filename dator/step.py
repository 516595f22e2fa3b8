"""One optimiser step of DATOR training, serial or with the two encoders in two threads.

    serial_step(model, batch, optimizer, scheduler, config, device)       one thread (and DDP)
    with PathThreads() as paths:
        losses, next_batch = paths.step(model, batch, optimizer, scheduler, config, device,
                                        prefetch=lambda: make_batch(step + 1))

The RGB and depth backbones share nothing until the fusion, and they are most of a step's work
(tiny on one thread: 60% of its CPU time; fusion, heads and losses 21%, the batch 14%, the
optimiser 5%). PathThreads runs one of them in a worker thread, forward and backward,
while the calling thread runs the other; the fusion, heads and losses run in between on the
calling thread, and meanwhile the worker builds the next batch (prefetch). So two threads keep
two cores busy with one torch intra-op thread each: no OpenMP team waiting on itself (two
intra-op threads on our busy 2-core machines were 3x slower than one).

The backward is cut at the encoders' outputs: the loss is back-propagated to detached copies of
f_rgb^enc and f_depth^enc, then each encoder's graph from its copy's gradient. The cut is made in
serial_step too, and every tensor is computed by the same operations in the same order in either
case, so a run gives the same bits with one thread or two (tests/test_dator_train.py checks it).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import nullcontext

import torch

from simgen_dator.config import DatorConfig
from simgen_dator.data import TrainBatch
from simgen_dator.losses import class_margin_loss, label_loss, path_loss, reid_loss


def cpu_has_bf16() -> bool:
    """Whether this CPU computes bf16 natively (avx512_bf16 / AMX, as oneDNN reports it);
    without, autocast emulates it, far slower than fp32."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def to_memory_format(model: torch.nn.Module, config: DatorConfig) -> torch.nn.Module:
    """With train.channels_last, the model's 4-D weights (the patch embeddings, the weighing net)
    in NHWC memory, in place, the same values; otherwise the model as it is."""
    return model.to(memory_format=torch.channels_last) if config.train.channels_last else model


def _tensors(batch: TrainBatch, device, config: DatorConfig):
    rgb = torch.from_numpy(batch.rgb).to(device, non_blocking=True)
    depth = torch.from_numpy(batch.depth).to(device, non_blocking=True)
    if config.train.channels_last:
        # Otherwise the layouts stay as the batch has them (the colour crops arrive in NHWC
        # strides, being stacked from HWC images): making them contiguous changes which
        # convolution kernel runs, and so the default run's last bits.
        rgb, depth = (x.contiguous(memory_format=torch.channels_last) for x in (rgb, depth))
    attributes = None if batch.attributes is None else torch.from_numpy(batch.attributes)
    return (rgb, depth,
            torch.from_numpy(batch.keep_rgb).to(device),
            torch.from_numpy(batch.keep_depth).to(device),
            torch.from_numpy(batch.labels).to(device),
            None if attributes is None else attributes.to(device))


def _autocast(config: DatorConfig, device):
    if config.train.bf16:
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return nullcontext()


def total_loss(out, labels, keep_rgb, keep_depth, config: DatorConfig, attributes=None):
    """(loss, ce, triplet, aux, labelled, classed): CE + batch-hard triplet, plus the auxiliary
    per-path losses and the label heads' CE (against attributes, (B, 3)), each with its weight,
    and the class-margin triplet (train.class_margin)."""
    t = config.train
    loss, ce, triplet = reid_loss(
        out.logits, out.feat, labels, label_smoothing=t.label_smoothing, margin=t.triplet_margin
    )
    aux = torch.zeros((), device=loss.device)
    if out.path_logits is not None and t.path_loss_weight > 0:
        for logits, feat, keep in zip(out.path_logits, out.path_feats, (keep_rgb, keep_depth),
                                      strict=True):
            aux = aux + path_loss(logits, feat, labels, keep,
                                  label_smoothing=t.label_smoothing, margin=t.triplet_margin)
        loss = loss + t.path_loss_weight * aux
    labelled = torch.zeros((), device=loss.device)
    if out.label_logits is not None and t.label_loss_weight > 0:
        if attributes is None:
            raise ValueError("the label heads need the batch's attributes")
        labelled = label_loss(out.label_logits, attributes, label_smoothing=t.label_smoothing)
        loss = loss + t.label_loss_weight * labelled
    classed = torch.zeros((), device=loss.device)
    if t.class_margin > 0:
        if attributes is None:
            raise ValueError("the class margin needs the batch's attributes")
        classed = class_margin_loss(out.feat.float(), labels, attributes[:, 0], t.class_margin)
        loss = loss + classed
    return loss, ce, triplet, aux, labelled, classed


def _cut(features: torch.Tensor) -> torch.Tensor:
    """A leaf copy of an encoder's output: the loss's backward stops there."""
    return features.detach().requires_grad_(features.requires_grad)


def _encoder_backward(features: torch.Tensor, leaf: torch.Tensor) -> None:
    if features.requires_grad and leaf.grad is not None:
        torch.autograd.backward(features, leaf.grad)


def _finish(out, tensors, config) -> tuple[list[float], torch.Tensor]:
    _, _, keep_rgb, keep_depth, labels, attributes = tensors
    parts = total_loss(out, labels, keep_rgb, keep_depth, config, attributes)
    return [part.item() for part in parts], parts[0]


def serial_step(model, batch: TrainBatch, optimizer, scheduler, config: DatorConfig, device,
                cut: bool | None = None) -> list[float]:
    """One step on the calling thread. cut: back-propagate through the encoders' cut (the bits
    PathThreads gives); default yes, except for a DDP wrapper, whose gradient hooks need the
    whole forward and backward to go through it."""
    tensors = _tensors(batch, device, config)
    rgb, depth, keep_rgb, keep_depth, *_ = tensors
    optimizer.zero_grad(set_to_none=True)
    if cut is None:
        cut = not isinstance(model, torch.nn.parallel.DistributedDataParallel)
    if not cut:
        with _autocast(config, device):
            out = model(rgb, depth, keep_rgb=keep_rgb, keep_depth=keep_depth)
        losses, loss = _finish(out, tensors, config)
        loss.backward()
    else:
        with _autocast(config, device):
            f_rgb, f_depth = model.encode_rgb(rgb), model.encode_depth(depth)
            leaves = _cut(f_rgb), _cut(f_depth)
            out = model.fuse(*leaves, model.grid_of(rgb), keep_rgb, keep_depth)
        losses, loss = _finish(out, tensors, config)
        loss.backward()
        _encoder_backward(f_rgb, leaves[0])
        _encoder_backward(f_depth, leaves[1])
    optimizer.step()
    scheduler.step()
    return losses


class PathThreads:
    """A worker thread for the RGB encoder and the next batch (see the module doc).

    Ctrl-C is held while a step runs and raised as KeyboardInterrupt when the next one starts:
    an interrupt inside the two threads' autograd work (the calling thread's backward beside
    the worker's) could leave the worker waiting, and the exit waits for the worker."""

    def __init__(self) -> None:
        self.pool: ThreadPoolExecutor | None = None
        self.interrupted = False
        self._previous_handler = None

    def __enter__(self) -> PathThreads:
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dator-rgb")
        if threading.current_thread() is threading.main_thread():
            self._previous_handler = signal.signal(signal.SIGINT, self._hold_interrupt)
        return self

    def __exit__(self, *exc) -> None:
        assert self.pool is not None
        if self._previous_handler is not None:
            signal.signal(signal.SIGINT, self._previous_handler)
            self._previous_handler = None
        self.pool.shutdown(wait=True, cancel_futures=True)
        self.pool = None
        if exc[0] is None:
            self.check_interrupt()  # Ctrl-C during the last step still ends in an interrupt

    def _hold_interrupt(self, signum, frame) -> None:
        self.interrupted = True

    def check_interrupt(self) -> None:
        """KeyboardInterrupt if Ctrl-C came since the last step began."""
        if self.interrupted:
            self.interrupted = False
            raise KeyboardInterrupt

    def submit(self, fn: Callable, *args) -> Future:
        assert self.pool is not None, "use PathThreads as a context manager"
        return self.pool.submit(fn, *args)

    def step(self, model, batch: TrainBatch, optimizer, scheduler, config: DatorConfig, device,
             prefetch: Callable[[], TrainBatch] | None = None
             ) -> tuple[list[float], Future | None]:
        """serial_step's result, computed in two threads; and the future of prefetch()."""
        self.check_interrupt()
        tensors = _tensors(batch, device, config)
        rgb, depth, keep_rgb, keep_depth, *_ = tensors
        optimizer.zero_grad(set_to_none=True)

        def encode_rgb():  # autocast and grad mode are per thread: set them here too
            with torch.enable_grad(), _autocast(config, device):
                return model.encode_rgb(rgb)

        rgb_future = self.submit(encode_rgb)
        with _autocast(config, device):
            f_depth = model.encode_depth(depth)
        f_rgb = rgb_future.result()
        upcoming = self.submit(prefetch) if prefetch is not None else None
        with _autocast(config, device):
            leaves = _cut(f_rgb), _cut(f_depth)
            out = model.fuse(*leaves, model.grid_of(rgb), keep_rgb, keep_depth)
        losses, loss = _finish(out, tensors, config)
        loss.backward()
        rgb_backward = self.submit(_encoder_backward, f_rgb, leaves[0])
        _encoder_backward(f_depth, leaves[1])
        rgb_backward.result()
        optimizer.step()
        scheduler.step()
        return losses, upcoming


def as_batch(value: TrainBatch | Future) -> TrainBatch:
    return value.result() if isinstance(value, Future) else value
