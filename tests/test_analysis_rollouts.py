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


def test_every_variable_and_coordinate_has_a_long_name_and_units():
    ds = rollouts.synthetic_rollouts(n_tasks=1, n_conditions=2, n_repeats=1, n_time=5)
    described = [n for n in ds.variables if n in rollouts.DESCRIPTIONS]
    assert {"hidden", "hand", "target", "excitation", "time", "direction"} <= set(described)
    for name in described:
        assert ds[name].attrs["long_name"] and ds[name].attrs["units"], name
    assert ds["hand"].attrs["units"] == "m" and ds["time"].attrs["units"] == "s"


def test_booleans_and_none_in_attrs_survive_a_netcdf_round_trip(tmp_path):
    ds = rollouts.synthetic_rollouts(n_tasks=1, n_conditions=2, n_repeats=1, n_time=5)
    ds.attrs.update(noise=True, hard=False, note=None, n=3)
    ds["hidden"].attrs["centred"] = False
    rollouts.save_rollouts(ds, tmp_path / "r.nc")
    back = rollouts.load_rollouts(tmp_path / "r.nc")
    for key in ("noise", "hard", "note"):
        assert back.attrs[key] is ds.attrs[key], key
    assert back.attrs["n"] == 3  # numbers come back as numpy scalars, as netCDF stores them
    assert back["hidden"].attrs["centred"] is False and "cabra_json_attrs" not in back.attrs
    assert "noise" not in ds.attrs.get("cabra_json_attrs", "")  # the caller's dataset is not changed


def test_a_failed_save_leaves_the_old_file_whole(tmp_path, monkeypatch):
    path = tmp_path / "r.nc"
    ds = rollouts.synthetic_rollouts(n_tasks=1, n_conditions=2, n_repeats=1, n_time=5)
    rollouts.save_rollouts(ds, path)
    before = path.read_bytes()

    def disk_full(self, tmp, **kwargs):
        open(tmp, "wb").write(b"CDF partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", disk_full)
    with pytest.raises(OSError, match="No space left"):
        rollouts.save_rollouts(ds, path)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["r.nc"]


def test_complevel_zero_writes_uncompressed_even_from_a_compressed_file(tmp_path):
    import h5py

    ds = rollouts.synthetic_rollouts(n_tasks=2, n_conditions=3, n_repeats=2, n_time=20)
    rollouts.save_rollouts(ds, tmp_path / "zipped.nc", complevel=4)
    with h5py.File(tmp_path / "zipped.nc") as f:
        assert f["hidden"].compression == "gzip"
    again = rollouts.load_rollouts(tmp_path / "zipped.nc")  # carries the file's encoding
    rollouts.save_rollouts(again, tmp_path / "plain.nc", complevel=0)
    with h5py.File(tmp_path / "plain.nc") as f:
        assert f["hidden"].compression is None and f["hidden"].chunks is None  # contiguous
    back = rollouts.load_rollouts(tmp_path / "plain.nc")
    assert np.array_equal(back["hidden"].values, ds["hidden"].values, equal_nan=True)
    with pytest.raises(ValueError, match="complevel: expected an int from 0"):
        rollouts.save_rollouts(ds, tmp_path / "bad.nc", complevel=10)
