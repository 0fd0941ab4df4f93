r"""Figure 5 (``fig:dsa-subspaces``): teacher vs student dynamics (DSA) and geometry (overlap).

A 2 x 2 grid of 5 x 5 task x task matrices over the five compound tasks: DSA distance on top
(lower: more similar dynamics), principal-subspace overlap below (mean cos^2 of the principal
angles; higher: more shared geometry), the teacher (``m = 12``) left and the student
(``m = 25``) right. Each DSA cell shows our exact solver (:func:`cabra_analysis.dsa.compare`,
the colour) and, below it in parentheses, dsa-metric 2.0.2 on the same reduced data
(``backend="dsa-metric"``), read from ``data/dsa_metric/fig5_dsa_metric.nc``. The overlap colour
bar marks the chance overlap of random ``m``-subspaces of R^256 for both ``m``
(:func:`cabra_analysis.subspace.random_overlap_baseline`, 10,000 pairs).

Data
----
- Teacher: the shipped teacher's rates ``h = softplus(x)``
  (:func:`cabra_models.experiments.rollout.teacher_rollouts`, ``noise=True``: its training noise makes the
  four repeats differ).
- Student: the shipped student's perturbed state ``h~_t`` (what its readout reads), from
  :func:`cabra_models.experiments.rollout.student_rollouts` with ``noise=True`` (the teacher's training noise
  in the demonstrations the student's encoder reads, so the repeats differ); its core state
  ``h_t`` is recorded too (``variable core``) and used in the sensitivity table.
- 128 trials per task: the 32 test directions x 4 noise repeats, delay 50, 200-step movement;
  movement-epoch samples only (the 200 samples after the go cue), each task PCA-reduced on its
  own (centred over its trials and time) to ``m`` dims; DSA with ``n_delays=90`` (the paper's
  lag p = 90), HAVOK rank 150, ``score_method="euclidean"``.

Choices where the paper is silent (``../shared/FIGURES.md``)
-------------------------------------------------------------
- Movement epoch, per-task PCA, teacher rates, student ``h~_t``; repeats = noise seeds with each
  network's training noise on (the student's through its demonstrations).
- Off-diagonal means over all 20 ordered pairs (our DSA is symmetric; dsa-metric's too, it
  scores each unordered pair once).
- The rotational-sense claim is tested with the paper's own pairs: same sense CW-F8Inv and
  CCW-Reach, opposite sense CW-CCW and CCW-F8Inv; the contrast is the mean of the opposite
  pairs minus the mean of the same pairs, its spread a bootstrap over trials (``n_boot``
  resamples of each task's 128 trials with replacement, seeded).
- Colour scales: one DSA scale shared by teacher and student (so their levels compare), overlap
  on [0, 1].

Commands
--------
``python -m figures.fig5_dsa_subspaces --recompute-dsa-metric`` reruns dsa-metric on these
rollouts (minutes, ~3.5 GB) and writes ``data/dsa_metric/fig5_dsa_metric.nc``; ``prepare()``
refuses that file, naming this command, if the weights or conditions it was computed from (a
hash in its attrs) or its rollouts (a numeric fingerprint, to 1e-4) are not these.
``--sensitivity`` writes the table of off-diagonal means under other choices (epoch, state,
``m``, the protocol's other open points); ``--time`` times ``prepare()`` from cached rollouts.

Examples
--------
>>> Fig5Config().m_teacher, Fig5Config().m_student, Fig5Config().rank
(12, 25, 150)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from cabra_analysis import dims, dsa
from cabra_analysis.rank import effective_rank
from cabra_analysis.subspace import random_overlap_baseline, subspace_overlap
from figures import style
from figures.numbers import Number
from figures.paths import CACHE_DIR, DATA_DIR, OUT_DIR, MissingInput, cache_file, require

__all__ = ["DSA_METRIC_COMMAND", "DSA_METRIC_FILE", "Fig5Config", "Fig5Data", "StaleInput",
           "Variant", "VARIANTS", "attach_dsa_metric", "compute", "draw", "load_dsa_metric", "numbers", "offdiag_mean",
           "panel_dsa", "panel_overlap", "prepare", "recompute_dsa_metric", "rollouts",
           "select_states", "sensitivity", "write_dsa_metric"]

log = logging.getLogger(__name__)
NAME = "fig5"
CACHE_VERSION = 1  # bump when compute() changes what it returns for the same config
DSA_METRIC_FILE = DATA_DIR / "dsa_metric" / "fig5_dsa_metric.nc"
DSA_METRIC_COMMAND = "OMP_NUM_THREADS=1 python -m figures.fig5_dsa_subspaces --recompute-dsa-metric"
FINGERPRINT_RTOL = 1e-4  # the shipped models' rollouts differ by ~1e-7 between CPUs
NETWORKS = ("teacher", "student")
SHORT = {"FullReach": "Reach", "FullCircleClk": "CW", "FullCircleCClk": "CCW", "Figure8": "F8",
         "Figure8Inv": "F8Inv"}
#: the paper's pairs for the rotational-sense claim (§4.3) and their paper_numbers ids
SAME_SENSE = (("FullCircleClk", "Figure8Inv", "dsa_student_circlecw_figure8inv"),
              ("FullCircleCClk", "FullReach", "dsa_student_circleccw_reach"))
OPPOSITE_SENSE = (("FullCircleClk", "FullCircleCClk", "dsa_student_circlecw_circleccw"),
                  ("FullCircleCClk", "Figure8Inv", "dsa_student_circleccw_figure8inv"))
STATE_NAMES = {"hidden": "h~_t (readout's state)", "core": "h_t (core)", "rates": "rates softplus(x)",
               "preactivation": "pre-activation x"}


class StaleInput(MissingInput):
    """An input file exists but was computed from other inputs (weights, conditions, rollouts).

    A :class:`~figures.paths.MissingInput`, so ``make_all`` reports it with the command that
    remakes it and renders the other figures.

    Examples
    --------
    >>> print(StaleInput("data/x.nc", "python -m make_x", "its hash is a, these inputs b"))
    data/x.nc was computed from other inputs (its hash is a, these inputs b); recompute it with: python -m make_x
    """

    def __init__(self, path: str | Path, command: str, why: str) -> None:
        self.path = Path(path)
        self.command = command
        FileNotFoundError.__init__(
            self, f"{path} was computed from other inputs ({why}); recompute it with: {command}")


@dataclass(frozen=True)
class Fig5Config:
    """Parameters of Figure 5 (see the module docstring for why these values).

    Examples
    --------
    >>> Fig5Config().trials_per_task
    128
    """

    tasks: tuple[str, ...] = ("FullReach", "FullCircleClk", "FullCircleCClk", "Figure8", "Figure8Inv")
    n_directions: int = 32  # the test directions 2 pi k / 32
    repeats: int = 4  # noise repeats per direction
    delay_steps: int = 50
    movement_steps: int = 200
    noise: bool = True
    seed: int = 0
    m_teacher: int = 12
    m_student: int = 25
    n_delays: int = 90
    rank: int = 150
    score_method: str = "euclidean"
    epoch: str = "movement"  # "movement" or "trial"
    teacher_state: str = "rates"  # teacher_rollouts' hidden: rates softplus(x)
    student_state: str = "hidden"  # "hidden" = h~_t, "core" = h_t
    n_boot: int = 10  # bootstrap resamples of trials for the rotational-sense contrast
    boot_seed: int = 0
    chance_samples: int = 10_000
    n_units: int = 256  # N of R^N for the chance overlap

    @property
    def trials_per_task(self) -> int:
        """Directions x repeats."""
        return self.n_directions * self.repeats

    def m(self, network: str) -> int:
        """PCA dimension of ``network`` ("teacher" or "student")."""
        return self.m_teacher if network == "teacher" else self.m_student

    def rollout_key(self) -> dict[str, Any]:
        """What the rollouts depend on (besides the weights)."""
        return dict(tasks=list(self.tasks), n_directions=self.n_directions, repeats=self.repeats,
                    delay_steps=self.delay_steps, movement_steps=self.movement_steps,
                    noise=self.noise, seed=self.seed)

    def dsa_key(self) -> dict[str, Any]:
        """What a DSA matrix depends on besides its rollouts."""
        return dict(m_teacher=self.m_teacher, m_student=self.m_student, n_delays=self.n_delays,
                    rank=self.rank, score_method=self.score_method, epoch=self.epoch,
                    teacher_state=self.teacher_state, student_state=self.student_state)


# ---------------------------------------------------------------------------- rollouts

def _rollout_path(config: Fig5Config, network: str, weights: dict[str, str],
                  cache_dir: Path | None) -> Path:
    return cache_file(f"{NAME}-rollouts-{network}", {**config.rollout_key(), **weights,
                                                     "version": CACHE_VERSION}, cache_dir, ".nc")


def rollouts(config: Fig5Config = Fig5Config(), cache_dir: Path | None = CACHE_DIR,
             refresh: bool = False, student_folder: Path | None = None) -> tuple[xr.Dataset, xr.Dataset]:
    """The shipped teacher's and student's (or ``student_folder``'s shipped student's) rollouts of
    Figure 5, cached as netCDF.

    Keyed by the conditions and both models' weight hashes. The student's dataset keeps only
    ``hidden`` (``h~_t``), ``core`` (``h_t``) and the small variables.

    Parameters
    ----------
    config : Fig5Config
    cache_dir : Path, optional
        ``None``: neither read nor write a cache.
    refresh : bool
        Roll out again and overwrite the cache.

    Returns
    -------
    (xarray.Dataset, xarray.Dataset)
        Teacher and student, dims (task, condition, repeat, time, unit).
    """
    import torch

    from cabra_analysis.rollouts import load_rollouts, save_rollouts
    from cabra_models.experiments.rollout import student_rollouts, teacher_rollouts
    from cabra_models.persistence.checkpoint import weights_hash
    from cabra_models.persistence.zoo import load_student, load_teacher
    from cabra_models.plant.tasks import direction_grid
    from cabra_models.runtime import torch_settings

    require(DATA_DIR / "teacher" / "weights.safetensors",
            "python -m cabra_models ship-teacher runs/teacher/best.pt")
    folder = Path(student_folder or DATA_DIR / "student")
    require(folder / "weights.safetensors", "python -m cabra_models ship-student runs/student/best.pt")
    teacher, student = load_teacher(), load_student(folder)
    weights = dict(teacher=weights_hash(teacher), student=weights_hash(student))
    phis = np.asarray(direction_grid("test"), dtype=np.float64)
    if phis.size != config.n_directions:  # other grids: evenly spaced, as the test grid
        phis = np.linspace(0, 2 * np.pi, config.n_directions + 1, dtype=np.float32)[:-1].astype(float)
    out = []
    for network in NETWORKS:
        path = None if cache_dir is None else _rollout_path(config, network, weights, cache_dir)
        if path is not None and path.exists() and not refresh:
            log.debug("fig5: rollouts from %s", path)
            out.append(load_rollouts(path))
            continue
        t0 = time.perf_counter()
        with torch_settings(threads=1), torch.no_grad():
            if network == "teacher":
                ds = teacher_rollouts(teacher, list(config.tasks), directions=phis,
                                      repeats=config.repeats,
                                      movement_steps=config.movement_steps,
                                      delay_steps=config.delay_steps, noise=config.noise,
                                      seed=config.seed)
            else:
                ds = student_rollouts(student, teacher, list(config.tasks), directions=phis,
                                      repeats=config.repeats, delay_steps=config.delay_steps,
                                      noise=config.noise, seed=config.seed)
                ds = ds[["hidden", "core", "hand", "teacher_hand", "target", "excitation"]]
        log.info("fig5: %s rollouts in %.1f s", network, time.perf_counter() - t0)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            save_rollouts(ds, path, complevel=1)
        out.append(ds)
    return out[0], out[1]


def _movement_mask(ds: xr.Dataset, movement_steps: int) -> np.ndarray:
    """Samples of the movement epoch: the ``epoch`` coordinate if there is one, else the
    ``movement_steps`` samples after the go cue (``25 + delay_steps``; sample ``t + 1``
    follows step ``t``)."""
    if "epoch" in ds.coords:
        return np.asarray(ds["epoch"].values == "movement")
    from cabra_models.plant.tasks import STABLE_STEPS

    go = STABLE_STEPS + int(ds.attrs["delay_steps"])
    sample = np.arange(ds.sizes[dims.TIME])
    return (sample >= go + 1) & (sample <= go + movement_steps)


def select_states(ds: xr.Dataset, network: str, config: Fig5Config) -> xr.DataArray:
    """The states Figure 5 analyses: (task, condition, repeat, time, unit), float64.

    ``config.epoch``: "movement" (the samples after the go cue), "extension" and "retraction"
    (its first and second half: Lazzari et al.'s split of the full tasks), or "trial" (every sample but the reset, sample 0, where every network's state
    is 0). The teacher's ``teacher_state``: "rates" (``hidden``) or "preactivation"
    (``x = softplus^-1(h)``); the student's ``student_state``: "hidden" or "core".

    Examples
    --------
    >>> from cabra_analysis.rollouts import synthetic_rollouts
    >>> ds = synthetic_rollouts(n_tasks=1, n_time=12).assign_coords(
    ...     epoch=("time", ["delay"] * 4 + ["movement"] * 8))
    >>> select_states(ds, "teacher", Fig5Config()).sizes["time"]
    8
    """
    if network == "teacher":
        state = config.teacher_state
        if state == "rates":
            da = ds["hidden"]
        elif state == "preactivation":
            h = ds["hidden"].astype(np.float64)
            da = xr.where(h > 30, h, np.log(np.expm1(np.maximum(h, 1e-12))))  # softplus^-1
        else:
            raise ValueError(f"teacher_state: expected 'rates' or 'preactivation', got {state!r}")
    elif network == "student":
        state = config.student_state
        if state not in ("hidden", "core"):
            raise ValueError(f"student_state: expected 'hidden' or 'core', got {state!r}")
        if state not in ds:
            raise ValueError(f"the student's rollouts lack {state!r}; they have {sorted(ds.data_vars)}")
        da = ds[state]
    else:
        raise ValueError(f"network: expected 'teacher' or 'student', got {network!r}")
    if config.epoch == "trial":
        keep = np.arange(ds.sizes[dims.TIME]) >= 1
    elif config.epoch in ("movement", "extension", "retraction"):
        keep = _movement_mask(ds, config.movement_steps)
        if config.epoch != "movement":
            idx = np.flatnonzero(keep)
            half = idx[: idx.size // 2] if config.epoch == "extension" else idx[idx.size // 2:]
            keep = np.zeros_like(keep)
            keep[half] = True
    else:
        raise ValueError(f"epoch: expected 'movement', 'extension', 'retraction' or 'trial', got "
                         f"{config.epoch!r}")
    out = da.isel({dims.TIME: np.flatnonzero(keep)}).transpose(
        dims.TASK, dims.CONDITION, dims.REPEAT, dims.TIME, dims.UNIT).astype(np.float64)
    if not np.isfinite(out.values).all():
        raise ValueError(f"{network}: the selected states are not all finite (epoch "
                         f"{config.epoch!r} covers padded samples?)")
    return out


# ---------------------------------------------------------------------------- provenance

def inputs_key(teacher: xr.Dataset, student: xr.Dataset, config: Fig5Config) -> dict[str, Any]:
    """What a DSA matrix of Figure 5 was computed from: weights, conditions, DSA parameters."""
    return dict(teacher_weights=str(teacher.attrs.get("checkpoint_hash", "none")),
                student_weights=str(student.attrs.get("checkpoint_hash", "none")),
                student_teacher_weights=str(student.attrs.get("teacher_checkpoint_hash", "none")),
                **config.rollout_key(), **config.dsa_key())


def inputs_hash(key: dict[str, Any]) -> str:
    """sha256 of :func:`inputs_key`'s JSON (sorted keys)."""
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


def fingerprint(states: xr.DataArray) -> np.ndarray:
    """Per task: mean, standard deviation and mean |.| of the selected states, (task, 3)."""
    x = states.values.reshape(states.sizes[dims.TASK], -1)
    return np.stack([x.mean(1), x.std(1), np.abs(x).mean(1)], axis=1)


# ---------------------------------------------------------------------------- the matrices

def offdiag_mean(M: xr.DataArray | np.ndarray) -> float:
    """Mean over the off-diagonal entries (all ordered pairs) of a square matrix.

    Examples
    --------
    >>> offdiag_mean(np.array([[0.0, 1.0], [3.0, 0.0]]))
    2.0
    """
    M = np.asarray(M, dtype=float)
    return float(M[~np.eye(M.shape[0], dtype=bool)].mean())


def _dsa(states: xr.DataArray, m: int, config: Fig5Config, backend: str = "cabra",
         progress: bool = False) -> xr.DataArray:
    return dsa.compare(states, n_delays=config.n_delays, rank=config.rank, n_components=m,
                       score_method=config.score_method, backend=backend, progress=progress)


def _pair(M: xr.DataArray, a: str, b: str) -> float:
    return float(M.sel({dims.TASK: a, dims.other(dims.TASK): b}))


def sense_contrast(M: xr.DataArray) -> dict[str, float]:
    """Same-sense and opposite-sense means of the paper's pairs, and their difference."""
    same = float(np.mean([_pair(M, a, b) for a, b, _ in SAME_SENSE]))
    opp = float(np.mean([_pair(M, a, b) for a, b, _ in OPPOSITE_SENSE]))
    return dict(same=same, opposite=opp, difference=opp - same,
                max_same=max(_pair(M, a, b) for a, b, _ in SAME_SENSE),
                min_opposite=min(_pair(M, a, b) for a, b, _ in OPPOSITE_SENSE))


def bootstrap_sense(states: xr.DataArray, m: int, config: Fig5Config) -> xr.Dataset:
    """The rotational-sense pairs' DSA over bootstrap resamples of each task's trials.

    Each resample draws, for each of the four tasks the pairs name, ``trials_per_task`` of its
    trials with replacement (seeded by ``config.boot_seed``), PCA-reduces and fits each task,
    and scores the four pairs with the exact solver.

    Returns
    -------
    xarray.Dataset
        ``pairs`` (bootstrap, pair) and ``difference`` (bootstrap): opposite minus same mean.
    """
    tasks = sorted({t for a, b, _ in SAME_SENSE + OPPOSITE_SENSE for t in (a, b)},
                   key=list(states[dims.TASK].values).index)
    trials = states.stack({dims.TRIAL: (dims.CONDITION, dims.REPEAT)}).transpose(
        dims.TASK, dims.TRIAL, dims.TIME, dims.UNIT)
    rng = np.random.default_rng(config.boot_seed)
    names = [f"{SHORT.get(a, a)}-{SHORT.get(b, b)}" for a, b, _ in SAME_SENSE + OPPOSITE_SENSE]
    values = np.empty((config.n_boot, len(names)))
    n = trials.sizes[dims.TRIAL]
    for k in range(config.n_boot):
        ops = {}
        for t in tasks:
            idx = rng.integers(0, n, n)
            x = trials.sel({dims.TASK: t}).values[idx]
            ops[t] = dsa.fit_operator(x, config.n_delays, rank=config.rank, n_components=m)
        for p, (a, b, _) in enumerate(SAME_SENSE + OPPOSITE_SENSE):
            values[k, p] = dsa.operator_distance(ops[a], ops[b], config.score_method)
        log.debug("fig5: bootstrap %d/%d", k + 1, config.n_boot)
    pairs = xr.DataArray(values, dims=(dims.BOOTSTRAP, "pair"), coords={"pair": names})
    ns = len(SAME_SENSE)
    diff = pairs.isel(pair=slice(ns, None)).mean("pair") - pairs.isel(pair=slice(0, ns)).mean("pair")
    return xr.Dataset({"pairs": pairs, "difference": diff},
                      attrs=dict(method="bootstrap over trials", n_boot=config.n_boot,
                                 seed=config.boot_seed))


@dataclass
class Fig5Data:
    """Everything Figure 5 draws and reports (what :func:`prepare` computes and caches).

    Attributes
    ----------
    config : Fig5Config
    matrices : xarray.Dataset
        ``dsa_teacher``, ``dsa_student`` (ours), ``dsa_metric_teacher``, ``dsa_metric_student``
        (NaN when not available), ``overlap_teacher``, ``overlap_student``; dims (task,
        task_other). Attrs: ``chance_teacher``, ``chance_student`` (sampled means),
        ``chance_q95_*``, ``dsa_metric_status`` and the timings.
    boot : xarray.Dataset
        :func:`bootstrap_sense` of the student.
    """

    config: Fig5Config
    matrices: xr.Dataset
    boot: xr.Dataset
    timings: dict[str, float] = field(default_factory=dict)

    def save(self, path: Path) -> None:
        """Write to one netCDF file (groups ``matrices`` and ``boot``)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        m = self.matrices.assign_attrs(config=json.dumps(asdict(self.config)),
                                       timings=json.dumps(self.timings))
        m.to_netcdf(path, engine="h5netcdf", group="matrices", mode="w")
        self.boot.to_netcdf(path, engine="h5netcdf", group="boot", mode="a")

    @classmethod
    def load(cls, path: Path) -> "Fig5Data":
        """Read what :meth:`save` wrote."""
        m = xr.load_dataset(path, engine="h5netcdf", group="matrices")
        b = xr.load_dataset(path, engine="h5netcdf", group="boot")
        cfg = json.loads(m.attrs.pop("config"))
        cfg["tasks"] = tuple(cfg["tasks"])
        timings = json.loads(m.attrs.pop("timings"))
        return cls(config=Fig5Config(**cfg), matrices=m, boot=b, timings=timings)


def compute(teacher: xr.Dataset, student: xr.Dataset, config: Fig5Config = Fig5Config(),
            progress: bool = False) -> Fig5Data:
    """The four matrices, the chance overlaps and the student's sense bootstrap.

    Parameters
    ----------
    teacher, student : xarray.Dataset
        Rollouts (:func:`rollouts`, or stand-ins in the same schema; the student's with
        ``hidden`` and ``core``).
    config : Fig5Config

    Returns
    -------
    Fig5Data
        dsa-metric's matrices NaN (see :func:`attach_dsa_metric`).
    """
    timings: dict[str, float] = {}
    mats: dict[str, xr.DataArray] = {}
    attrs: dict[str, Any] = {}
    states = {"teacher": select_states(teacher, "teacher", config),
              "student": select_states(student, "student", config)}
    for network in NETWORKS:
        m = config.m(network)
        t0 = time.perf_counter()
        mats[f"overlap_{network}"] = subspace_overlap(states[network], m)
        chance = random_overlap_baseline(states[network].sizes[dims.UNIT], m,
                                         n_samples=config.chance_samples, seed=config.seed)
        attrs[f"chance_{network}"] = float(chance["mean"])
        attrs[f"chance_q95_{network}"] = float(chance["q95"])
        timings[f"overlap_{network}"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        mats[f"dsa_{network}"] = _dsa(states[network], m, config, progress=progress)
        timings[f"dsa_{network}"] = time.perf_counter() - t0
        log.info("fig5: %s DSA (exact) in %.1f s", network, timings[f"dsa_{network}"])
        mats[f"dsa_metric_{network}"] = xr.full_like(mats[f"dsa_{network}"], np.nan)
    t0 = time.perf_counter()
    boot = bootstrap_sense(states["student"], config.m_student, config)
    timings["bootstrap_student"] = time.perf_counter() - t0
    log.info("fig5: student bootstrap (%d resamples) in %.1f s", config.n_boot,
             timings["bootstrap_student"])
    matrices = xr.Dataset({k: v.copy() for k, v in mats.items()})
    for k in matrices.data_vars:
        matrices[k].attrs = {}
    matrices.attrs = dict(attrs, dsa_metric_status="not used",
                          inputs_hash=inputs_hash(inputs_key(teacher, student, config)),
                          teacher_weights=str(teacher.attrs.get("checkpoint_hash", "none")),
                          student_weights=str(student.attrs.get("checkpoint_hash", "none")))
    return Fig5Data(config=config, matrices=matrices, boot=boot, timings=timings)


def attach_dsa_metric(data: Fig5Data, dsa_metric: xr.Dataset | None, status: str) -> Fig5Data:
    """``data`` with dsa-metric's matrices (checked by :func:`load_dsa_metric`) in place of NaN.

    Examples
    --------
    >>> d = attach_dsa_metric(_demo_data(), None, "not used")
    >>> bool(np.isnan(d.matrices["dsa_metric_teacher"]).all())
    True
    """
    mats = data.matrices.copy()
    for network in NETWORKS:
        var = f"dsa_metric_{network}"
        mats[var] = (xr.full_like(mats[f"dsa_{network}"], np.nan) if dsa_metric is None
                     else dsa_metric[network].rename(None).reindex_like(mats[f"dsa_{network}"]))
        mats[var].attrs = {}
    mats.attrs["dsa_metric_status"] = status
    return replace(data, matrices=mats)


# ---------------------------------------------------------------------------- dsa-metric file

def write_dsa_metric(path: Path, teacher: xr.Dataset, student: xr.Dataset,
                     config: Fig5Config = Fig5Config(), backend: str = "dsa-metric",
                     progress: bool = True) -> xr.Dataset:
    """Run ``backend`` (dsa-metric) on Figure 5's reduced data and write the labelled result.

    The file holds ``teacher`` and ``student`` (task, task_other) matrices and, in attrs, the
    inputs' hash (:func:`inputs_key`: both weight hashes, conditions, DSA parameters), each
    network's state fingerprint, the package version, the command, the wall time and the
    backend (``"cabra"`` only in tests, where dsa-metric would take too long).

    Examples
    --------
    >>> import tempfile
    >>> config = _tiny_config()
    >>> teacher, student = _standin_rollouts(config)
    >>> path = Path(tempfile.mkdtemp()) / "dm.nc"
    >>> res = write_dsa_metric(path, teacher, student, config, backend="cabra", progress=False)
    >>> res["student"].dims, load_dsa_metric(path, teacher, student, config).attrs["backend"]
    (('task', 'task_other'), 'cabra')
    """
    key = inputs_key(teacher, student, config)
    out, attrs = {}, {}
    t0 = time.perf_counter()
    for ds, network in ((teacher, "teacher"), (student, "student")):
        states = select_states(ds, network, config)
        t1 = time.perf_counter()
        M = _dsa(states, config.m(network), config, backend=backend, progress=progress)
        log.info("fig5: %s DSA (%s) in %.1f s", network, backend, time.perf_counter() - t1)
        attrs[f"seconds_{network}"] = time.perf_counter() - t1
        attrs[f"fingerprint_{network}"] = json.dumps(fingerprint(states).tolist())
        if "dsa_metric_version" in M.attrs:
            attrs["dsa_metric_version"] = M.attrs["dsa_metric_version"]
        attrs["seed"] = M.attrs.get("seed", -1)
        out[network] = M.copy()
        out[network].attrs = {}
    res = xr.Dataset(out, attrs=dict(
        attrs, backend=backend, inputs_hash=inputs_hash(key), inputs=json.dumps(key, sort_keys=True),
        command=DSA_METRIC_COMMAND, seconds=time.perf_counter() - t0,
        created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        description="DSA (euclidean) between the five compound tasks of Figure 5, computed by "
                    "dsa-metric's DSA class on the same PCA-reduced movement-epoch states as our "
                    "exact solver; off-diagonal entries symmetric, diagonal 0"))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    res.to_netcdf(path, engine="h5netcdf", mode="w")
    return res


def load_dsa_metric(path: Path, teacher: xr.Dataset, student: xr.Dataset,
                    config: Fig5Config = Fig5Config()) -> xr.Dataset:
    """The shipped dsa-metric matrices, refused unless computed from these inputs.

    Raises
    ------
    figures.paths.MissingInput
        No file at ``path`` (naming :data:`DSA_METRIC_COMMAND`).
    StaleInput
        Its inputs' hash (weights, conditions, DSA parameters) is not these inputs', or a
        network's state fingerprint differs by more than ``FINGERPRINT_RTOL`` (other rollouts).

    Examples
    --------
    >>> import tempfile
    >>> config = _tiny_config()
    >>> teacher, student = _standin_rollouts(config)
    >>> path = Path(tempfile.mkdtemp()) / "dm.nc"
    >>> _ = write_dsa_metric(path, teacher, student, config, backend="cabra", progress=False)
    >>> try:
    ...     load_dsa_metric(path, teacher, student, replace(config, rank=6))
    ... except StaleInput as err:
    ...     print(str(err).split("; ")[1])
    they differ in rank)
    """
    require(path, DSA_METRIC_COMMAND)
    res = xr.load_dataset(path, engine="h5netcdf")
    key = inputs_key(teacher, student, config)
    want = inputs_hash(key)
    got = res.attrs.get("inputs_hash", "missing")
    if got != want:
        theirs = json.loads(res.attrs.get("inputs", "{}"))
        diff = sorted(k for k in set(key) | set(theirs) if key.get(k) != theirs.get(k))
        raise StaleInput(path, DSA_METRIC_COMMAND,
                         f"its inputs hash is {got[:12]}, these rollouts' {want[:12]}; they differ "
                         f"in {', '.join(diff) or 'the hash only'}")
    for ds, network in ((teacher, "teacher"), (student, "student")):
        ours = fingerprint(select_states(ds, network, config))
        theirs = np.asarray(json.loads(res.attrs.get(f"fingerprint_{network}", "[]")))
        if theirs.shape != ours.shape or not np.allclose(theirs, ours, rtol=FINGERPRINT_RTOL,
                                                         atol=1e-9):
            raise StaleInput(path, DSA_METRIC_COMMAND,
                             f"the same weights and conditions, but the {network}'s states differ "
                             f"from those it was computed from (fingerprint beyond "
                             f"{FINGERPRINT_RTOL:g} relative)")
    if list(res["teacher"][dims.TASK].values) != list(config.tasks):
        raise StaleInput(path, DSA_METRIC_COMMAND, "its tasks are not these")
    return res


def recompute_dsa_metric(config: Fig5Config = Fig5Config(), path: Path = DSA_METRIC_FILE,
                         cache_dir: Path | None = CACHE_DIR) -> xr.Dataset:
    """``--recompute-dsa-metric``: dsa-metric on the (cached) rollouts, written to ``path``."""
    teacher, student = rollouts(config, cache_dir)
    return write_dsa_metric(path, teacher, student, config)


# ---------------------------------------------------------------------------- prepare

def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False,
            config: Fig5Config = Fig5Config(), use_cache: bool = True,
            inputs: tuple[xr.Dataset, xr.Dataset] | None = None,
            dsa_metric_path: Path | None = DSA_METRIC_FILE) -> Fig5Data:
    """Figure 5's data, from the cache when it is there (keyed by config, weights and rollouts).

    Parameters
    ----------
    cache_dir : Path, optional
        Cache folder (default ``.cache/figures``): rollouts and the computed matrices.
    refresh : bool
        Recompute (the rollouts too) and overwrite the cache.
    config : Fig5Config
    use_cache : bool
        ``False`` neither reads nor writes the matrices' cache file.
    inputs : (xarray.Dataset, xarray.Dataset), optional
        Teacher and student rollouts to use instead of the shipped models' (tests).
    dsa_metric_path : Path or None
        The shipped dsa-metric result; ``None`` draws without it (tests).

    Raises
    ------
    figures.paths.MissingInput
        A shipped model, or the dsa-metric file, is missing; :class:`StaleInput` if the
        dsa-metric file was computed from other inputs.

    Examples
    --------
    >>> config = _tiny_config()
    >>> data = prepare(None, config=config, inputs=_standin_rollouts(config),
    ...                dsa_metric_path=None, use_cache=False)
    >>> data.matrices["dsa_student"].shape, data.matrices.attrs["dsa_metric_status"]
    ((5, 5), 'not used')
    """
    teacher, student = inputs if inputs is not None else rollouts(config, cache_dir, refresh)
    dm, status = None, "not used"
    if dsa_metric_path is not None:  # checked before any long work
        dm = load_dsa_metric(Path(dsa_metric_path), teacher, student, config)
        status = f"{Path(dsa_metric_path).name}, dsa-metric {dm.attrs.get('dsa_metric_version', '?')}"
    key = {**asdict(config), "inputs": inputs_hash(inputs_key(teacher, student, config)),
           "fingerprint": fingerprint(select_states(student, "student", config)).round(6).tolist(),
           "version": CACHE_VERSION}
    path = cache_file(NAME, key, cache_dir, ".nc")
    if use_cache and not refresh and path.exists():
        log.debug("fig5: cache %s", path)
        data = Fig5Data.load(path)
    else:
        data = compute(teacher, student, config)
        if use_cache:
            data.save(path)
    return attach_dsa_metric(data, dm, status)


# ---------------------------------------------------------------------------- panels

def _labels(M: xr.DataArray) -> list[str]:
    return [SHORT.get(t, str(t)) for t in M[dims.TASK].values]


def _heatmap(ax: Axes, M: xr.DataArray, cmap: str, vmin: float, vmax: float, text,
             title: str):
    n = M.shape[0]
    im = ax.imshow(np.asarray(M), cmap=cmap, vmin=vmin, vmax=vmax, origin="upper")
    labels = _labels(M)
    ax.set_xticks(range(n), labels, rotation=45, ha="right")
    ax.set_yticks(range(n), labels)
    ax.tick_params(length=0)
    for s in ax.spines.values():
        s.set_visible(False)
    mid = 0.5 * (vmin + vmax)
    for i in range(n):
        for j in range(n):
            v = float(M[i, j])
            ax.text(j, i, text(i, j), ha="center", va="center", fontsize=4.6,
                    color="white" if (v > mid) == (cmap == "viridis_r") else "black")
    ax.set_title(title, pad=3)
    return im


def panel_dsa(ax: Axes, data: Fig5Data, network: str, vmax: float | None = None):
    """DSA between the five tasks for ``network``: ours (colour, top number) and dsa-metric's
    (in parentheses). Returns the image for a colour bar.

    Examples
    --------
    >>> from figures.fig5_dsa_subspaces import _demo_data
    >>> im = panel_dsa(Figure().add_subplot(), _demo_data(), "student")
    """
    M = data.matrices[f"dsa_{network}"]
    P = data.matrices[f"dsa_metric_{network}"]
    if vmax is None:
        vmax = float(np.nanmax([data.matrices[f"dsa_{n}"].max() for n in NETWORKS]))

    def text(i, j):
        if i == j:
            return ""
        p = float(P[i, j])
        return f"{float(M[i, j]):.3f}" + ("" if np.isnan(p) else f"\n({p:.3f})")

    m = data.config.m(network)
    return _heatmap(ax, M, "viridis_r", 0.0, vmax, text,
                    f"{network}: DSA (m = {m}), mean {offdiag_mean(M):.3f}")


def panel_overlap(ax: Axes, data: Fig5Data, network: str):
    """Principal-subspace overlap between the five tasks for ``network``. Returns the image.

    Examples
    --------
    >>> from figures.fig5_dsa_subspaces import _demo_data
    >>> im = panel_overlap(Figure().add_subplot(), _demo_data(), "teacher")
    """
    M = data.matrices[f"overlap_{network}"]
    m = data.config.m(network)
    return _heatmap(ax, M, "magma", 0.0, 1.0, lambda i, j: f"{float(M[i, j]):.2f}",
                    f"{network}: overlap (m = {m}), mean {offdiag_mean(M):.2f}")


def draw(data: Fig5Data) -> Figure:
    """Figure 5: DSA (top) and subspace overlap (bottom), teacher (left) and student (right).

    Examples
    --------
    >>> len(draw(_demo_data()).axes)
    6
    """
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN * 0.72, 5.0))
        gs = fig.add_gridspec(2, 3, width_ratios=[1, 1, 0.05], wspace=0.35, hspace=0.45,
                              left=0.1, right=0.9, bottom=0.09, top=0.93)
        vmax = float(max(data.matrices[f"dsa_{n}"].max() for n in NETWORKS))
        im = None
        for col, network in enumerate(NETWORKS):
            im = panel_dsa(fig.add_subplot(gs[0, col]), data, network, vmax)
        cb = fig.colorbar(im, cax=fig.add_subplot(gs[0, 2]))
        has_metric = bool(np.isfinite(data.matrices["dsa_metric_teacher"]).any())
        cb.set_label("DSA distance" + ("\n(dsa-metric in parentheses)" if has_metric else ""))
        for col, network in enumerate(NETWORKS):
            im = panel_overlap(fig.add_subplot(gs[1, col]), data, network)
        cax = fig.add_subplot(gs[1, 2])
        cb = fig.colorbar(im, cax=cax)
        marks = []
        for network, ls, name in zip(NETWORKS, ("--", ":"), ("dashed", "dotted")):
            c = data.matrices.attrs[f"chance_{network}"]
            cax.axhline(c, color="cyan", lw=1.2, ls=ls)
            marks.append(f"{name}: chance, m = {data.config.m(network)} ({c:.3f})")
        cb.set_label("overlap (mean cos$^2$)\n" + "\n".join(marks), fontsize=5.5)
    return fig


# ---------------------------------------------------------------------------- numbers

def _claim(id_: str, what: str, ok: bool, note: str) -> Number:
    return Number(id_, NAME, "§4.3 claim: " + what, 1.0 if ok else 0.0,
                  "supported (1) / not (0)", note=note)


def numbers(data: Fig5Data) -> list[Number]:
    """Every Figure 5 number of the paper, both solvers' DSA, and each §4.3 claim as 1/0.

    Examples
    --------
    >>> ids = [n.id for n in numbers(_demo_data())]
    >>> "fig5_dsa_student_offdiag" in ids and "fig5_claim_rotational_sense" in ids
    True
    """
    c, mt = data.config, data.matrices
    conds = (f"{c.trials_per_task} trials/task ({c.n_directions} dirs x {c.repeats} noise repeats), "
             f"delay {c.delay_steps}, {c.epoch} epoch")
    out: list[Number] = []
    ov = {n: offdiag_mean(mt[f"overlap_{n}"]) for n in NETWORKS}
    chance = {n: mt.attrs[f"chance_{n}"] for n in NETWORKS}
    for n, pid in zip(NETWORKS, ("overlap_teacher_offdiag_mean", "overlap_student_offdiag_mean")):
        out.append(Number(f"fig5_overlap_{n}_offdiag", NAME,
                          f"{n} principal-subspace overlap, off-diagonal mean (m = {c.m(n)})",
                          ov[n], "mean cos^2", paper_id=pid,
                          note=f"{conds}; state {STATE_NAMES[c.teacher_state if n == 'teacher' else c.student_state]}"))
    for n, pid in zip(NETWORKS, ("overlap_chance_m12", "overlap_chance_m25")):
        out.append(Number(f"fig5_overlap_chance_m{c.m(n)}", NAME,
                          f"chance overlap of random {c.m(n)}-dim subspaces of R^{c.n_units}",
                          chance[n], "mean cos^2", paper_id=pid if c.m(n) in (12, 25) else None,
                          note=f"{c.chance_samples} QR pairs; analytic m/N = {c.m(n) / c.n_units:.4f}"))
    ratio = ov["student"] / chance["student"]
    out.append(Number("fig5_overlap_student_over_chance", NAME,
                      "student overlap off-diagonal mean / chance (paper: under 2x)", ratio, "x chance"))
    out.append(Number("fig5_overlap_teacher_over_chance", NAME,
                      "teacher overlap off-diagonal mean / chance", ov["teacher"] / chance["teacher"],
                      "x chance"))
    solvers = (("", "dsa", "exact solver (cabra)"), ("_dsa_metric", "dsa_metric", "dsa-metric 2.0.2"))
    dsa_mean = {}
    for suffix, var, label in solvers:
        for n, pid in zip(NETWORKS, ("dsa_teacher_offdiag_mean", "dsa_student_offdiag_mean")):
            M = mt[f"{var}_{n}"]
            v = offdiag_mean(M)
            dsa_mean[var, n] = v
            if np.isnan(v):
                continue
            out.append(Number(f"fig5_dsa_{n}_offdiag{suffix}", NAME,
                              f"{n} DSA between tasks, off-diagonal mean, {label}", v, "euclidean",
                              paper_id=pid if not suffix else None,
                              note=f"{conds}; m={c.m(n)}, n_delays={c.n_delays}, rank={c.rank}"))
        M = mt[f"{var}_student"]
        if np.isnan(offdiag_mean(M)):
            continue
        for a, b, pid in SAME_SENSE + OPPOSITE_SENSE:
            out.append(Number(f"fig5_{pid}{suffix}", NAME,
                              f"student DSA, {SHORT[a]} vs {SHORT[b]}, {label}", _pair(M, a, b),
                              "euclidean", paper_id=pid if not suffix else None))
    # the rotational-sense statement, beside the paper's pairs' values
    from figures.numbers import load_paper_numbers

    pn = {e["id"]: e["value"] for e in load_paper_numbers()}
    p_same = float(np.mean([pn[i] for _, _, i in SAME_SENSE]))
    p_opp = float(np.mean([pn[i] for _, _, i in OPPOSITE_SENSE]))
    sc = sense_contrast(mt["dsa_student"])
    spread = float(data.boot["difference"].std(dims.BOOTSTRAP, ddof=1))
    boot_q = data.boot["difference"].quantile([0.05, 0.95], dims.BOOTSTRAP).values
    out += [
        Number("fig5_sense_same_mean", NAME, "student DSA, mean of the same-sense pairs "
               "(CW-F8Inv, CCW-Reach)", sc["same"], "euclidean", note=f"paper: {p_same:.3f}"),
        Number("fig5_sense_opposite_mean", NAME, "student DSA, mean of the opposite-sense pairs "
               "(CW-CCW, CCW-F8Inv)", sc["opposite"], "euclidean", note=f"paper: {p_opp:.3f}"),
        Number("fig5_sense_difference", NAME, "student DSA, opposite-sense minus same-sense mean",
               sc["difference"], "euclidean", note=f"paper: {p_opp - p_same:.3f}"),
        Number("fig5_sense_difference_boot_sd", NAME,
               "bootstrap SD (over trials) of that difference", spread, "euclidean",
               note=f"{c.n_boot} resamples of each task's {c.trials_per_task} trials; 5-95% "
                    f"{boot_q[0]:.4f} to {boot_q[1]:.4f}"),
        Number("fig5_sense_difference_over_sd", NAME, "that difference / its bootstrap SD",
               sc["difference"] / spread if spread > 0 else float("inf"), "SD"),
    ]
    if not np.isnan(offdiag_mean(mt["dsa_metric_student"])):
        scm = sense_contrast(mt["dsa_metric_student"])
        out.append(Number("fig5_sense_difference_dsa_metric", NAME,
                          "student DSA, opposite- minus same-sense mean, dsa-metric", scm["difference"],
                          "euclidean"))
    # §4.3 claims
    offd = lambda M: np.asarray(M)[~np.eye(M.shape[0], dtype=bool)]  # noqa: E731
    t_ov_min = float(offd(mt["overlap_teacher"]).min())
    out.append(_claim("fig5_claim_teacher_overlap_high", "teacher overlap uniformly high (0.69)",
                      t_ov_min > 0.5, f"criterion: every off-diagonal teacher overlap > 0.5; min "
                      f"{t_ov_min:.3f}, mean {ov['teacher']:.3f}"))
    out.append(_claim("fig5_claim_student_overlap_under_2x_chance",
                      "student overlap less than 2x its random baseline", ratio < 2,
                      f"off-diagonal mean {ov['student']:.4f} = {ratio:.2f} x chance {chance['student']:.4f}"))
    s_ov_max = float(offd(mt["overlap_student"]).max())
    out.append(_claim("fig5_claim_student_overlap_below_teacher",
                      "student subspaces separated, the teacher's shared (every student pair below "
                      "every teacher pair)", s_ov_max < t_ov_min,
                      f"student max {s_ov_max:.3f} vs teacher min {t_ov_min:.3f}"))
    for var, label in (("dsa", "exact"), ("dsa_metric", "dsa-metric")):
        t, s = dsa_mean[var, "teacher"], dsa_mean[var, "student"]
        if np.isnan(t) or np.isnan(s):
            continue
        sfx = "" if var == "dsa" else "_dsa_metric"
        t_max = float(offd(mt[f"{var}_teacher"]).max())
        out.append(_claim(f"fig5_claim_teacher_dsa_uniformly_low{sfx}",
                          f"teacher DSA uniformly low ({label})", t_max < s,
                          f"criterion: every teacher pair below the student's mean; teacher max "
                          f"{t_max:.4f}, student mean {s:.4f}"))
        out.append(_claim(f"fig5_claim_student_dsa_higher{sfx}",
                          f"student DSA materially higher than the teacher's ({label})", s > 1.5 * t,
                          f"criterion: student mean > 1.5 x teacher mean (paper 0.25/0.12 = 2.1); "
                          f"ours {s:.4f}/{t:.4f} = {s / t:.2f}"))
        scv = sense_contrast(mt[f"{var}_student"])
        out.append(_claim(f"fig5_claim_sense_pairs_ordered{sfx}",
                          f"each same-sense pair below each opposite-sense pair ({label})",
                          scv["max_same"] < scv["min_opposite"],
                          f"same max {scv['max_same']:.4f}, opposite min {scv['min_opposite']:.4f}"))
    out.append(_claim("fig5_claim_rotational_sense",
                      "student DSA organised by rotational sense: same-sense mean below opposite-sense "
                      "mean by more than 2 bootstrap SD", sc["difference"] > 2 * spread,
                      f"difference {sc['difference']:.4f}, bootstrap SD {spread:.4f} "
                      f"({c.n_boot} resamples)"))
    return out


# ---------------------------------------------------------------------------- sensitivity

@dataclass(frozen=True)
class Variant:
    """One row of the sensitivity table: the baseline config with some choices changed.

    ``m="effective"`` sets each network's ``m`` to its measured 95% effective rank (mean over
    the tasks, rounded, on that variant's states). ``pca_fit``: "task" (per task, the
    baseline), "trial" (fitted on the whole trial, applied to the epoch), "shared" (one basis
    fitted on all five tasks). ``scale``: "none" or "zscore" (each component to unit
    variance). ``repeats``: keep only the first ``repeats`` noise repeats of each direction.
    """

    name: str
    group: str
    overrides: tuple[tuple[str, Any], ...] = ()
    m: str | None = None
    pca_fit: str = "task"
    scale: str = "none"
    repeats: int | None = None


VARIANTS: tuple[Variant, ...] = (
    Variant("baseline (movement, rates / h~_t, m = 12 / 25)", "paper's choices"),
    Variant("whole trial", "sensitivity", (("epoch", "trial"),)),
    Variant("student h_t (core)", "sensitivity", (("student_state", "core"),)),
    Variant("m = measured 95% effective rank", "sensitivity", m="effective"),
    Variant("extension only (first 100 movement samples)", "protocol", (("epoch", "extension"),)),
    Variant("retraction only (last 100 movement samples)", "protocol", (("epoch", "retraction"),)),
    Variant("PCA fitted on the whole trial", "protocol", pca_fit="trial"),
    Variant("one PCA basis shared by the five tasks", "protocol", pca_fit="shared"),
    Variant("components z-scored", "protocol", scale="zscore"),
    Variant("32 trials (one repeat per direction)", "protocol", repeats=1),
    Variant("teacher pre-activation x", "protocol", (("teacher_state", "preactivation"),)),
    Variant("n_delays = 30", "protocol", (("n_delays", 30),)),
    Variant("rank = 50", "protocol", (("rank", 50),)),
)


def _effective_m(states: xr.DataArray) -> int:
    er = effective_rank(states, n_boot=1)
    return int(round(float(er["rank"].mean())))


def _reduce(states: xr.DataArray, base: xr.DataArray, m: int, v: Variant) -> list[np.ndarray]:
    """Per task (trials, time, m) arrays under the variant's PCA choices."""
    K = states.sizes[dims.TASK]
    X = states.values.reshape(K, -1, states.sizes[dims.TIME], states.sizes[dims.UNIT])
    fit = base.values.reshape(K, -1, base.sizes[dims.UNIT])  # samples the PCA is fitted on
    shared = None
    if v.pca_fit == "shared":
        flat = fit.reshape(-1, fit.shape[-1])
        _, _, vt = np.linalg.svd(flat - flat.mean(0), full_matrices=False)
        shared = (flat.mean(0), vt[:m].T)
    out = []
    for k in range(K):
        if shared is None:
            mu = fit[k].mean(0)
            _, _, vt = np.linalg.svd(fit[k] - mu, full_matrices=False)
            W = vt[:m].T
        else:
            mu, W = shared
        Z = (X[k] - mu) @ W  # (trials, time, m)
        if v.scale == "zscore":
            Z = Z / Z.reshape(-1, m).std(0)
        out.append(Z)
    return out


def _variant_row(teacher: xr.Dataset, student: xr.Dataset, base_config: Fig5Config,
                 v: Variant) -> dict[str, Any]:
    config = replace(base_config, **dict(v.overrides))
    row: dict[str, Any] = {"variant": v.name, "group": v.group}
    t0 = time.perf_counter()
    for ds, network in ((teacher, "teacher"), (student, "student")):
        keep = {dims.REPEAT: slice(0, v.repeats)}
        states = select_states(ds, network, config).isel(keep)
        m = _effective_m(states) if v.m == "effective" else config.m(network)
        fit_states = (select_states(ds, network, replace(config, epoch="trial")).isel(keep)
                      if v.pca_fit == "trial" else states)
        reduced = _reduce(states, fit_states, m, v)
        ov = subspace_overlap(states, m)
        D = dsa.compare(dict(zip(list(states[dims.TASK].values), reduced)),
                        n_delays=config.n_delays, rank=min(config.rank, config.n_delays * m),
                        score_method=config.score_method, progress=False)
        row[f"m_{network}"] = m
        row[f"overlap_{network}"] = offdiag_mean(ov)
        row[f"dsa_{network}"] = offdiag_mean(D)
        if network == "student":
            sc = sense_contrast(D)
            row["student_same"], row["student_opposite"] = sc["same"], sc["opposite"]
    row["seconds"] = time.perf_counter() - t0
    log.info("fig5 sensitivity: %s in %.0f s", v.name, row["seconds"])
    return row


def sensitivity(teacher: xr.Dataset, student: xr.Dataset, config: Fig5Config = Fig5Config(),
                variants: Sequence[Variant] = VARIANTS) -> list[dict[str, Any]]:
    """Off-diagonal means (overlap, DSA with the exact solver) of both networks per variant.

    Returns
    -------
    list of dict
        One row per variant: ``variant``, ``group``, ``m_*``, ``overlap_*``, ``dsa_*``,
        ``student_same``, ``student_opposite``, ``seconds``.
    """
    return [_variant_row(teacher, student, config, v) for v in variants]


def sensitivity_markdown(rows: list[dict[str, Any]], paper: dict[str, float] | None = None) -> str:
    """The rows as a markdown table (values to 3-4 digits), with the paper's row first."""
    head = ("| variant | m (T / S) | overlap T | overlap S | DSA T | DSA S | S same-sense | "
            "S opposite-sense |")
    lines = [head, "|" + "---|" * 8]
    if paper:
        lines.append(f"| paper | 12 / 25 | {paper['ov_t']:.2f} | {paper['ov_s']:.2f} | "
                     f"{paper['dsa_t']:.2f} | {paper['dsa_s']:.2f} | {paper['same']:.2f} | "
                     f"{paper['opp']:.2f} |")
    for r in rows:
        lines.append(f"| {r['variant']} | {r['m_teacher']} / {r['m_student']} | "
                     f"{r['overlap_teacher']:.3f} | {r['overlap_student']:.3f} | "
                     f"{r['dsa_teacher']:.4f} | {r['dsa_student']:.4f} | {r['student_same']:.4f} | "
                     f"{r['student_opposite']:.4f} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- tests and docs

@lru_cache(maxsize=2)
def _demo_data(seed: int = 0) -> Fig5Data:
    """Tiny stand-in data for the docstring examples and tests (seconds, no models); the same
    object for the same seed (do not modify it)."""
    config = _tiny_config()
    t, s = _standin_rollouts(config, seed)
    return compute(t, s, config)


def _tiny_config() -> Fig5Config:
    return Fig5Config(n_directions=4, repeats=2, m_teacher=3, m_student=4, n_delays=3, rank=8,
                      n_boot=2, chance_samples=200, n_units=16, movement_steps=20, delay_steps=5)


def _standin_rollouts(config: Fig5Config, seed: int = 0) -> tuple[xr.Dataset, xr.Dataset]:
    """Synthetic teacher and student rollouts in the schema, with an epoch coordinate."""
    from cabra_analysis.rollouts import synthetic_rollouts

    n_time = 1 + 25 + config.delay_steps + config.movement_steps + 5
    epoch = np.array(["stable"] * 26 + ["delay"] * config.delay_steps
                     + ["movement"] * config.movement_steps + ["hold"] * 5)
    out = []
    for k, network in enumerate(NETWORKS):
        ds = synthetic_rollouts(n_tasks=len(config.tasks), n_conditions=config.n_directions,
                                n_repeats=config.repeats, n_time=n_time, n_units=config.n_units,
                                seed=seed + 10 * k)
        ds = ds.assign_coords({dims.TASK: list(config.tasks), "epoch": (dims.TIME, epoch)})
        ds.attrs.update(model=network, checkpoint_hash=f"standin-{network}-{seed}",
                        delay_steps=config.delay_steps)
        if network == "student":
            ds["core"] = ds["hidden"] - ds["perturbation"]
            ds.attrs["teacher_checkpoint_hash"] = f"standin-teacher-{seed}"
        out.append(ds)
    return out[0], out[1]


# ---------------------------------------------------------------------------- command line

def main(argv: Sequence[str] | None = None) -> int:
    """``python -m figures.fig5_dsa_subspaces``: recompute the dsa-metric file, the sensitivity
    table, or time ``prepare()`` from cached rollouts."""
    p = argparse.ArgumentParser(prog="python -m figures.fig5_dsa_subspaces",
                                description="Figure 5's slow parts, one at a time.")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--recompute-dsa-metric", action="store_true",
                   help=f"run dsa-metric (minutes, ~3.5 GB) and write {DSA_METRIC_FILE}")
    g.add_argument("--sensitivity", action="store_true",
                   help="off-diagonal means under other choices -> OUT/fig5_sensitivity.{md,json}")
    g.add_argument("--time", action="store_true",
                   help="time prepare() from cached rollouts (the matrices recomputed)")
    p.add_argument("--cache", type=Path, default=CACHE_DIR, help="cache folder (rollouts)")
    p.add_argument("--out", type=Path, default=OUT_DIR, help="folder for the sensitivity table")
    p.add_argument("--dsa-metric-file", type=Path, default=DSA_METRIC_FILE)
    p.add_argument("--only", nargs="+", metavar="N", type=int,
                   help="--sensitivity: only these variant rows (0 = baseline)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    logging.getLogger("figures").setLevel(logging.INFO)
    config = Fig5Config()
    if args.recompute_dsa_metric:
        res = recompute_dsa_metric(config, args.dsa_metric_file, args.cache)
        sys.stdout.write(f"wrote {args.dsa_metric_file} in {res.attrs['seconds']:.0f} s: teacher "
                         f"{offdiag_mean(res['teacher']):.4f}, student {offdiag_mean(res['student']):.4f}\n")
        return 0
    t0 = time.perf_counter()
    teacher, student = rollouts(config, args.cache)
    loaded = time.perf_counter() - t0
    if args.sensitivity:
        variants = VARIANTS if args.only is None else [VARIANTS[i] for i in args.only]
        rows = sensitivity(teacher, student, config, variants)
        from figures.numbers import load_paper_numbers

        pn = {e["id"]: e["value"] for e in load_paper_numbers()}
        paper = dict(ov_t=pn["overlap_teacher_offdiag_mean"], ov_s=pn["overlap_student_offdiag_mean"],
                     dsa_t=pn["dsa_teacher_offdiag_mean"], dsa_s=pn["dsa_student_offdiag_mean"],
                     same=np.mean([pn[i] for _, _, i in SAME_SENSE]),
                     opp=np.mean([pn[i] for _, _, i in OPPOSITE_SENSE]))
        args.out.mkdir(parents=True, exist_ok=True)
        stem = "fig5_sensitivity" if args.only is None else "fig5_sensitivity_" + "_".join(map(str, args.only))
        md = sensitivity_markdown(rows, paper)
        (args.out / f"{stem}.md").write_text(md + "\n")
        (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")
        sys.stdout.write(md + "\n")
        return 0
    import tempfile

    t1 = time.perf_counter()
    data = prepare(args.cache, config=config, use_cache=False, inputs=(teacher, student),
                   dsa_metric_path=args.dsa_metric_file)
    computed = time.perf_counter() - t1
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        style.save(draw(data), Path(tmp), "fig5", ("png", "pdf"))
    drawn = time.perf_counter() - t1
    sys.stdout.write(
        f"Figure 5 from cached rollouts: load {loaded:.1f} s; " + ", ".join(
            f"{k} {v:.1f} s" for k, v in data.timings.items())
        + f"; prepare total {computed:.1f} s; draw + save {drawn:.1f} s; all "
        f"{time.perf_counter() - t0:.1f} s\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
