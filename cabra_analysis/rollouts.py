"""Model rollouts as xarray Datasets: the schema, its check, netCDF I/O and a synthetic factory.

Schema
------
Dimensions (names in :mod:`cabra_analysis.dims`):

==============  =====================================================================
``task``        task (rule); coordinate: task names (str)
``condition``   reach condition; coordinate ``direction`` (radians) on this dim
``repeat``      repeated trials of one task and condition (different noise)
``time``        time step; coordinate: time in seconds from trial start
``unit``        hidden unit of the network's core (cortex)
``muscle``      muscle; coordinate: muscle names
``xy``          Cartesian coordinate, ``["x", "y"]``
``input``       network input channel
``code``        adapter / option code (student only)
==============  =====================================================================

Data variables (leading dims ``task, condition, repeat, time`` for all):

================  ===============  =========  =========================================
name              last dim         required   meaning
================  ===============  =========  =========================================
``hidden``        ``unit``         yes        core hidden state h_t
``hand``          ``xy``           yes        fingertip position (m)
``target``        ``xy``           yes        target position (m)
``excitation``    ``muscle``       yes        muscle excitation in [0, 1]
``perturbation``  ``unit``         no         adapter perturbation Delta_k(h_t) (student)
``inputs``        ``input``        no         network inputs u_t
``codes``         ``code``         no         code probabilities per step (student)
================  ===============  =========  =========================================

Attributes (provenance, all required): ``model`` (e.g. "teacher", "student"),
``checkpoint_hash`` (sha256 of the weights, or "none"), ``seed`` (int), ``cabra_version``,
``dt`` (s per step).

Every variable and coordinate carries CF-style ``long_name`` and ``units`` (``"1"`` for
dimensionless; :data:`DESCRIPTIONS`, set by :func:`describe`). netCDF attributes cannot hold
booleans or ``None``: :func:`save_rollouts` writes such values as JSON text and lists their names in
the attribute ``cabra_json_attrs``, and :func:`load_rollouts` gives them back as they were.

Example
-------
>>> from cabra_analysis import rollouts
>>> ds = rollouts.synthetic_rollouts(n_tasks=2, n_conditions=4, n_repeats=2, n_time=20, seed=0)
>>> rollouts.validate_rollouts(ds) is ds
True
>>> ds["hidden"].dims
('task', 'condition', 'repeat', 'time', 'unit')
"""

from __future__ import annotations

import json
from os import PathLike
from typing import Iterable

import numpy as np
import xarray as xr

from . import dims
from ._version import cabra_version
from .files import atomic_output

__all__ = [
    "LEADING_DIMS",
    "VARIABLES",
    "REQUIRED_VARIABLES",
    "REQUIRED_ATTRS",
    "DESCRIPTIONS",
    "describe",
    "validate_rollouts",
    "save_rollouts",
    "load_rollouts",
    "synthetic_rollouts",
]

LEADING_DIMS = (dims.TASK, dims.CONDITION, dims.REPEAT, dims.TIME)
#: variable name -> its last dim
VARIABLES = {
    "hidden": dims.UNIT,
    "hand": dims.XY,
    "target": dims.XY,
    "excitation": dims.MUSCLE,
    "perturbation": dims.UNIT,
    "inputs": dims.INPUT,
    "codes": dims.CODE,
}
REQUIRED_VARIABLES = ("hidden", "hand", "target", "excitation")
REQUIRED_ATTRS = ("model", "checkpoint_hash", "seed", "cabra_version", "dt")
#: CF-style ``(long_name, units)`` of the variables and coordinates rollouts carry ("1": dimensionless)
DESCRIPTIONS = {
    "hidden": ("hidden state of the network's core (the perturbed state the readout reads, for the student)", "1"),
    "core": ("LSTM core state before the adapters", "1"),
    "delta": ("active adapter perturbation", "1"),
    "perturbation": ("adapter perturbation of the core state", "1"),
    "hand": ("fingertip position", "m"),
    "teacher_hand": ("teacher's fingertip position", "m"),
    "target": ("target position", "m"),
    "excitation": ("muscle excitation", "1"),
    "teacher_excitation": ("teacher's muscle excitation", "1"),
    "inputs": ("network inputs", "1"),
    "cues": ("task cue inputs", "1"),
    "codes": ("weight of each code at each step", "1"),
    "boundary": ("segment boundary probability", "1"),
    "sigma": ("cumulative boundary: weight of the second segment", "1"),
    "segment_codes": ("code of each segment", "1"),
    "code_probs": ("code probabilities of each segment", "1"),
    "boundary_step": ("step of the segment boundary", "1"),
    "task_probs": ("encoder's task probabilities", "1"),
    "time": ("time from trial start", "s"),
    "direction": ("reach direction", "rad"),
    "epoch": ("task epoch", "1"),
}
JSON_ATTRS = "cabra_json_attrs"  # names of the attrs stored as JSON text (booleans, None)
MUSCLES = ("pectoralis", "deltoid", "brachioradialis", "triceps_lateral", "biceps", "triceps_long")


def validate_rollouts(ds: xr.Dataset, required: Iterable[str] = REQUIRED_VARIABLES) -> xr.Dataset:
    """Check a rollout Dataset against the schema; return it unchanged.

    Parameters
    ----------
    ds : xarray.Dataset
        Rollouts.
    required : iterable of str, default ``REQUIRED_VARIABLES``
        Variables that must be present. Any schema variable present must have the
        schema's dims in order.

    Returns
    -------
    xarray.Dataset
        ``ds`` itself.

    Raises
    ------
    ValueError
        Naming every missing dimension, variable, coordinate or attribute, and every
        variable with the wrong dims.

    Example
    -------
    >>> ds = synthetic_rollouts(n_tasks=1, n_conditions=2, n_repeats=1, n_time=5)
    >>> validate_rollouts(ds.drop_vars("hand"))
    Traceback (most recent call last):
    ...
    ValueError: rollouts do not match the schema: missing variable(s) ['hand']
    """
    if not isinstance(ds, xr.Dataset):
        raise TypeError(f"expected an xarray.Dataset of rollouts, got {type(ds).__name__}")
    required = [required] if isinstance(required, str) else list(required)  # one name, not its letters
    problems = []
    missing_dims = [d for d in LEADING_DIMS if d not in ds.dims]
    if missing_dims:
        problems.append(f"missing dimension(s) {missing_dims}")
    missing_vars = [v for v in required if v not in ds.data_vars]
    if missing_vars:
        problems.append(f"missing variable(s) {missing_vars}")
    for name, last in VARIABLES.items():
        if name in ds.data_vars:
            expected = LEADING_DIMS + (last,)
            if tuple(ds[name].dims) != expected:
                problems.append(f"variable {name!r} has dims {tuple(ds[name].dims)}, expected {expected}")
    for coord in (dims.TASK, dims.TIME, "direction"):
        if coord not in ds.coords:
            problems.append(f"missing coordinate {coord!r}")
    missing_attrs = [a for a in REQUIRED_ATTRS if a not in ds.attrs]
    if missing_attrs:
        problems.append(f"missing attribute(s) {missing_attrs}")
    if problems:
        raise ValueError("rollouts do not match the schema: " + "; ".join(problems))
    return ds


def save_rollouts(ds: xr.Dataset, path: str | PathLike, complevel: int = 4) -> None:
    """Validate and write rollouts to netCDF (h5netcdf), compressed with zlib unless ``complevel=0``.

    Parameters
    ----------
    ds : xarray.Dataset
        Rollouts matching the schema.
    path : str or path-like
        Output file (``.nc``).
    complevel : int, default 4
        zlib compression level (1-9) of every data variable; 0 writes them uncompressed, which
        reads and writes several times faster (a cache on local disk) for files a few times larger.

    Example
    -------
    >>> import tempfile, pathlib
    >>> ds = synthetic_rollouts(n_tasks=1, n_conditions=2, n_repeats=1, n_time=5)
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "r.nc"
    >>> save_rollouts(ds, path)
    >>> load_rollouts(path)["hidden"].shape
    (1, 2, 1, 5, 16)
    """
    validate_rollouts(ds, required=[v for v in REQUIRED_VARIABLES])
    if not isinstance(complevel, (int, np.integer)) or isinstance(complevel, bool) or not 0 <= complevel <= 9:
        raise ValueError(f"complevel: expected an int from 0 (no compression) to 9, got {complevel!r}")
    # explicit for every numeric variable, so that a dataset read from a file does not keep that
    # file's compression and chunks; uncompressed variables are stored contiguous
    compressed = {"zlib": True, "complevel": int(complevel)}
    encoding = {
        name: dict(compressed) if complevel > 0 else {"compression": None, "chunksizes": None}
        for name, var in ds.data_vars.items()
        if np.issubdtype(var.dtype, np.number)
    }
    with atomic_output(path) as tmp:  # a failed write leaves the old file, not a shell
        encode_attrs(ds).to_netcdf(tmp, engine="h5netcdf", encoding=encoding)


def describe(ds: xr.Dataset) -> xr.Dataset:
    """Give every variable and coordinate of ``ds`` that :data:`DESCRIPTIONS` knows its ``long_name``
    and ``units``, where it has none; in place, and returned."""
    for name in list(ds.variables):
        if name in DESCRIPTIONS:
            long_name, units = DESCRIPTIONS[name]
            ds[name].attrs.setdefault("long_name", long_name)
            ds[name].attrs.setdefault("units", units)
    return ds


def _encode(attrs: dict) -> dict:
    json_keys = [k for k, v in attrs.items() if isinstance(v, (bool, np.bool_)) or v is None]
    if JSON_ATTRS in attrs:
        raise ValueError(f"attribute name {JSON_ATTRS!r} is reserved (it lists the attrs stored as JSON)")
    out = {k: (json.dumps(v if v is None else bool(v)) if k in json_keys else v) for k, v in attrs.items()}
    if json_keys:
        out[JSON_ATTRS] = ",".join(json_keys)
    return out


def _decode(attrs: dict) -> dict:
    keys = [k for k in str(attrs.get(JSON_ATTRS, "")).split(",") if k]
    return {k: (json.loads(v) if k in keys else v) for k, v in attrs.items() if k != JSON_ATTRS}


def encode_attrs(ds: xr.Dataset) -> xr.Dataset:
    """A shallow copy of ``ds`` whose booleans and ``None`` in attrs (its own and its variables') are JSON
    text that netCDF can store, their names listed in ``cabra_json_attrs`` (:func:`decode_attrs`)."""
    out = ds.copy()
    out.attrs = _encode(ds.attrs)
    for name in out.variables:
        out[name].attrs = _encode(ds[name].attrs)
    return out


def decode_attrs(ds: xr.Dataset) -> xr.Dataset:
    """Undo :func:`encode_attrs`, in place; returned."""
    ds.attrs = _decode(ds.attrs)
    for name in ds.variables:
        ds[name].attrs = _decode(ds[name].attrs)
    return ds


def load_rollouts(path: str | PathLike, required: Iterable[str] = REQUIRED_VARIABLES) -> xr.Dataset:
    """Load rollouts written by :func:`save_rollouts` and check them against the schema.

    Parameters
    ----------
    path : str or path-like
        netCDF file.
    required : iterable of str, default ``REQUIRED_VARIABLES``
        Variables that must be present.

    Returns
    -------
    xarray.Dataset
        Loaded into memory (the file is closed).

    Example
    -------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "r.nc"
    >>> save_rollouts(synthetic_rollouts(n_tasks=1, n_conditions=2, n_repeats=1, n_time=5), path)
    >>> load_rollouts(path).attrs["model"]
    'synthetic'
    """
    ds = decode_attrs(xr.load_dataset(path, engine="h5netcdf"))
    return validate_rollouts(ds, required=required)


def synthetic_rollouts(
    n_tasks: int = 3,
    n_conditions: int = 8,
    n_repeats: int = 2,
    n_time: int = 60,
    n_units: int = 16,
    n_latent: int = 4,
    n_codes: int = 4,
    dt: float = 0.01,
    noise: float = 0.05,
    seed: int = 0,
) -> xr.Dataset:
    """Seeded synthetic rollouts in the schema, for tests and docs.

    Each task has its own latent linear dynamics (damped rotations, ``n_latent`` dims)
    started from a condition-dependent state, mapped to ``n_units`` units through a
    task-specific random projection and a tanh, with additive noise per repeat. The
    hand follows a reach of 0.1 m towards the condition's direction; muscle excitations,
    inputs, an adapter perturbation (rank ``n_latent``) and code probabilities are
    filled with smooth functions of the state.

    Parameters
    ----------
    n_tasks, n_conditions, n_repeats, n_time, n_units, n_latent, n_codes : int
        Sizes.
    dt : float, default 0.01
        Seconds per step.
    noise : float, default 0.05
        Std of the unit noise.
    seed : int, default 0
        Seed of ``numpy.random.default_rng``; same seed, same dataset.

    Returns
    -------
    xarray.Dataset
        All schema variables, coordinates and provenance attrs (``model="synthetic"``).

    Example
    -------
    >>> ds = synthetic_rollouts(n_tasks=2, n_time=10, seed=1)
    >>> dict(ds.sizes)["task"], float(ds.time[1])
    (2, 0.01)
    """
    rng = np.random.default_rng(seed)
    K, C, R, T, N, M = n_tasks, n_conditions, n_repeats, n_time, n_units, n_latent
    direction = np.linspace(0, 2 * np.pi, C + 1)[:-1]
    hidden = np.empty((K, C, R, T, N))
    latent_all = np.empty((K, C, R, T, M))
    for k in range(K):
        Q, _ = np.linalg.qr(rng.standard_normal((M, M)))
        blocks = np.zeros((M, M))
        for i in range(0, M - 1, 2):
            angle = rng.uniform(0.05, 0.4)
            radius = rng.uniform(0.9, 0.99)
            blocks[i:i + 2, i:i + 2] = radius * np.array(
                [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
            )
        if M % 2:
            blocks[-1, -1] = rng.uniform(0.8, 0.99)
        A = Q @ blocks @ Q.T
        proj = rng.standard_normal((N, M)) / np.sqrt(M)
        z0 = np.stack([np.cos(direction), np.sin(direction)], axis=1) @ rng.standard_normal((2, M))
        z = np.empty((C, R, T, M))
        z[:, :, 0] = z0[:, None, :] + 0.1 * rng.standard_normal((C, R, M))
        for t in range(T - 1):
            z[:, :, t + 1] = z[:, :, t] @ A.T + 0.02 * rng.standard_normal((C, R, M))
        latent_all[k] = z
        hidden[k] = np.tanh(z @ proj.T) + noise * rng.standard_normal((C, R, T, N))
    s = np.linspace(0, 1, T)
    progress = 3 * s**2 - 2 * s**3
    unit_dir = np.stack([np.cos(direction), np.sin(direction)], axis=-1)  # (C, 2)
    target = np.broadcast_to(0.1 * unit_dir[None, :, None, None, :], (K, C, R, T, 2)).copy()
    hand = target * progress[None, None, None, :, None] + 0.002 * rng.standard_normal((K, C, R, T, 2))
    w_exc = rng.standard_normal((N, len(MUSCLES))) / np.sqrt(N)
    excitation = 1.0 / (1.0 + np.exp(-(hidden @ w_exc)))
    w_pert = rng.standard_normal((M, N)) / np.sqrt(M)
    perturbation = 0.1 * latent_all @ w_pert
    code_logits = latent_all @ rng.standard_normal((M, n_codes))
    codes = np.exp(code_logits - code_logits.max(-1, keepdims=True))
    codes /= codes.sum(-1, keepdims=True)
    rule = np.broadcast_to(np.eye(K)[:, None, None, None, :], (K, C, R, T, K))
    inputs = np.concatenate([rule, target], axis=-1)

    lead = LEADING_DIMS
    ds = xr.Dataset(
        {
            "hidden": (lead + (dims.UNIT,), hidden),
            "hand": (lead + (dims.XY,), hand),
            "target": (lead + (dims.XY,), target),
            "excitation": (lead + (dims.MUSCLE,), excitation),
            "perturbation": (lead + (dims.UNIT,), perturbation),
            "inputs": (lead + (dims.INPUT,), inputs),
            "codes": (lead + (dims.CODE,), codes),
        },
        coords={
            dims.TASK: [f"task{k}" for k in range(K)],
            dims.CONDITION: np.arange(C),
            "direction": (dims.CONDITION, direction),
            dims.REPEAT: np.arange(R),
            dims.TIME: np.arange(T) * dt,
            dims.UNIT: np.arange(N),
            dims.MUSCLE: list(MUSCLES),
            dims.XY: ["x", "y"],
            dims.INPUT: np.arange(K + 2),
            dims.CODE: np.arange(n_codes),
        },
        attrs=dict(model="synthetic", checkpoint_hash="none", seed=int(seed),
                   cabra_version=cabra_version(), dt=float(dt)),
    )
    return describe(ds)
