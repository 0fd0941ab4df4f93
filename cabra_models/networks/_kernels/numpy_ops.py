"""The two operations the fused loops hand to numpy: tanh, and products of a few rows or columns.

On the AMD EPYC CPUs this project is trained on, torch 2.13's CPU build is slow at both
(``python -m cabra_models.bench ops`` times each pair on the machine at hand; one thread):

* ``torch.tanh`` in float32: 22-38 us for one decoder step's (32, 256) block and 14-21 ms for a
  code-gradient chunk's (4096, 1280), where numpy's SIMD tanh took 5-8 us and 2.2-3.5 ms, within
  2 ulp of the float64 value (``tests/test_numpy_ops.py``).
* The bundled MKL reports no instruction set for these CPUs (``MKL_VERBOSE=1``); an adapter
  block's product, (6-11, 256) x (256, 256), took 15-35 us in torch and 10-25 us in numpy's
  OpenBLAS; the student's readout, (32, 256) x (256, 6), 10-18 against 4-8 us. The loops' other
  products stay in torch, which was as fast or faster at them (the LSTM's (32, 256) x (256, 1024);
  the readout's reverse and the feedback layer, with 6 and 14 inner terms).

The functions work on the tensors' memory through ``.numpy()``: CPU tensors without a graph, as
inside an autograd node's forward and backward.

>>> a, b, out = torch.ones(2, 3), torch.ones(3, 4), torch.empty(2, 4)
>>> with one_blas_thread():
...     mm_into(a, b, out)
>>> out.sum().item(), tanh_(torch.zeros(3)).tolist()
(24.0, [0.0, 0.0, 0.0])
"""
from __future__ import annotations

from contextlib import contextmanager
from functools import cache
from typing import Iterator

import numpy as np
import torch

__all__ = ["mm_into", "one_blas_thread", "tanh_", "tanh_into"]


def mm_into(a: torch.Tensor, b: torch.Tensor, out: torch.Tensor) -> None:
    """``out = a @ b`` by numpy's BLAS. ``b`` should be C-contiguous: numpy copies a transposed
    operand before it calls BLAS, which costs more than the product at these sizes."""
    np.matmul(a.numpy(), b.numpy(), out=out.numpy())


def tanh_(x: torch.Tensor) -> torch.Tensor:
    """tanh in place; returns ``x``."""
    np.tanh(x.numpy(), out=x.numpy())
    return x


def tanh_into(x: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """``out = tanh(x)``; returns ``out``."""
    np.tanh(x.numpy(), out=out.numpy())
    return out


@cache
def _controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """numpy's BLAS at one thread within the block: products this small gain nothing from a
    second thread, and torch's own threads may be holding the other core."""
    with _controller().limit(limits=1, user_api="blas"):
        yield
