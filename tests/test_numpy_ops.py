"""cabra_models.networks._kernels.numpy_ops: numpy's tanh and BLAS on torch tensors' memory."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info

from cabra_models.networks._kernels.numpy_ops import mm_into, one_blas_thread, tanh_, tanh_into


def test_tanh_is_within_two_ulp_of_the_float64_value_and_writes_where_told():
    gen = torch.Generator().manual_seed(0)
    x = torch.cat([torch.randn(20_000, generator=gen) * s for s in (1e-4, 0.1, 1.0, 5.0)])
    exact = torch.tanh(x.double())
    ulp = torch.from_numpy(np.spacing(exact.abs().float().numpy())).double()
    out = torch.full_like(x, float("nan"))
    assert tanh_into(x, out) is out
    assert ((out.double() - exact).abs() / ulp).max() <= 2.0
    y = x.clone()
    assert tanh_(y) is y and torch.equal(y, out)


def test_tanh_into_a_strided_block_leaves_the_rest_of_the_buffer():
    gates = torch.randn(4, 12)
    act = torch.zeros(4, 12)
    tanh_into(gates[:, 4:8], act[:, 4:8])
    torch.testing.assert_close(act[:, 4:8], torch.tanh(gates[:, 4:8]))
    assert not act[:, :4].any() and not act[:, 8:].any()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_mm_into_equals_torch_mm_on_row_blocks(dtype):
    gen = torch.Generator().manual_seed(1)
    a, b = torch.randn(9, 16, generator=gen, dtype=dtype), torch.randn(16, 8, generator=gen, dtype=dtype)
    out = torch.zeros(9, 8, dtype=dtype)
    mm_into(a[2:7], b, out[2:7])
    torch.testing.assert_close(out[2:7], a[2:7] @ b)
    assert not out[:2].any() and not out[7:].any()


def test_one_blas_thread_limits_numpys_blas_and_restores_it():
    def blas_threads():
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    before = blas_threads()
    with one_blas_thread():
        assert all(n == 1 for n in blas_threads())
    assert blas_threads() == before
