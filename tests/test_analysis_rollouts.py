"""Rollout schema, validation and netCDF round trip (cabra_analysis.rollouts)."""

import numpy as np
import pytest
import xarray as xr

from cabra_analysis import dims, rollouts


def small(**kw):
    return rollouts.synthetic_rollouts(n_tasks=2, n_conditions=3, n_repeats=2, n_time=12, **kw)


def test_synthetic_is_seeded_and_follows_schema():
    a, b, c = small(seed=3), small(seed=3), small(seed=4)
    xr.testing.assert_identical(a, b)
    assert not np.allclose(a["hidden"], c["hidden"])
    rollouts.validate_rollouts(a)
    for name, last in rollouts.VARIABLES.items():
        assert a[name].dims == rollouts.LEADING_DIMS + (last,)
    assert a.attrs["seed"] == 3 and a.attrs["model"] == "synthetic"
    np.testing.assert_allclose(np.diff(a[dims.TIME]), a.attrs["dt"])
    np.testing.assert_allclose(a["direction"], np.linspace(0, 2 * np.pi, 4)[:-1])


def test_netcdf_round_trip(tmp_path):
    ds = small(seed=1)
    path = tmp_path / "rollouts.nc"
    rollouts.save_rollouts(ds, path)
    back = rollouts.load_rollouts(path)
    xr.testing.assert_identical(ds, back)
    assert back["hidden"].encoding.get("zlib") or back["hidden"].encoding.get("compression") == "gzip"


def test_load_names_missing_variable_and_dim(tmp_path):
    ds = small()
    path = tmp_path / "broken.nc"
    ds.drop_vars("excitation").to_netcdf(path, engine="h5netcdf")
    with pytest.raises(ValueError, match=r"missing variable\(s\) \['excitation'\]"):
        rollouts.load_rollouts(path)
    no_repeat = ds.isel(repeat=0, drop=True)
    with pytest.raises(ValueError, match=r"missing dimension\(s\) \['repeat'\]"):
        rollouts.validate_rollouts(no_repeat)


def test_validate_names_wrong_dims_and_attrs():
    ds = small()
    bad = ds.assign(hand=ds["hand"].transpose(*(("xy",) + rollouts.LEADING_DIMS)))
    with pytest.raises(ValueError, match="variable 'hand' has dims"):
        rollouts.validate_rollouts(bad)
    no_attr = ds.copy()
    del no_attr.attrs["checkpoint_hash"]
    with pytest.raises(ValueError, match="checkpoint_hash"):
        rollouts.validate_rollouts(no_attr)
    with pytest.raises(TypeError, match="expected an xarray.Dataset"):
        rollouts.validate_rollouts(ds["hidden"])
