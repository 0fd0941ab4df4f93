"""Torch's process-wide settings, changed only inside a ``with`` block and restored after it.

Training and benchmarks want one thread per process, flushed denormals (the student) and a seeded
parameter initialisation; none of that may leak into the caller's session. Library code changes
these settings only through the two context managers here.

Example
-------
>>> import torch
>>> before = torch.get_num_threads()
>>> with torch_settings(threads=1):
...     torch.get_num_threads()
1
>>> torch.get_num_threads() == before
True
>>> with seeded(0):
...     a = torch.rand(2)
>>> with seeded(0):
...     b = torch.rand(2)
>>> bool((a == b).all())
True
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import torch

__all__ = ["rng_preserved", "seeded", "torch_settings"]


def _denormals_flushed() -> bool:
    """Whether denormal floats are flushed to zero now (torch offers a setter only)."""
    tiny = torch.tensor([1e-40], dtype=torch.float32)  # a float32 denormal
    return bool((tiny * 1.0 == 0).item())


@contextmanager
def torch_settings(*, threads: int | None = None, flush_denormal: bool | None = None) -> Iterator[None]:
    """Within the block, torch uses ``threads`` intra-op threads and flushes denormals or not
    (``None`` leaves a setting as it is); both are restored on exit, also after an error."""
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    old_threads, old_flush = torch.get_num_threads(), _denormals_flushed()
    try:
        if threads is not None:
            torch.set_num_threads(threads)
        if flush_denormal is not None:
            torch.set_flush_denormal(flush_denormal)
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.set_flush_denormal(old_flush)


@contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Run the block on torch's global generator seeded with ``seed`` (e.g. for ``nn.Module``
    initialisation, which draws from it), and restore the caller's generator state afterwards."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


@contextmanager
def rng_preserved() -> Iterator[None]:
    """Run the block (e.g. building a module whose weights are then loaded) without moving the
    caller's global torch generator: its state is restored afterwards."""
    with torch.random.fork_rng(devices=[]):
        yield
