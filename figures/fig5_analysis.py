r"""What Figure 5 analyses, shared by the figure, its dsa-metric matrices and its sensitivity study.

Contract
--------
:class:`Fig5Config`
    Every parameter of Figure 5 (conditions, states, epoch, ``m``, the DSA protocol, the
    bootstrap); :data:`SMALL` is a few trials of the shipped models, for examples (seconds).
:func:`rollouts`
    Figure 5's rollouts of the shipped models (:func:`figures.rollout_cache.shipped_rollouts`,
    cached under the figure's name).
:func:`select_states`
    The states analysed, (task, condition, repeat, time, unit) float64: the epoch's samples, chosen
    by the rollouts' ``epoch`` coordinate, of the network's chosen state.
:func:`dsa_matrix`, :func:`inputs_key`
    DSA between the tasks under the config's protocol, and what such a matrix depends on.
:data:`SAME_SENSE`, :data:`OPPOSITE_SENSE`, :func:`sense_contrast`, :func:`bootstrap_sense`
    The paper's rotational-sense pairs, their contrast and its bootstrap over trials.

Examples
--------
>>> Fig5Config().m("student"), SMALL.trials_per_task
(25, 4)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from cabra_analysis import dims, dsa
from figures.paths import CACHE_DIR
from figures.registry import usable_cores
from figures.rollout_cache import RolloutConditions, shipped_rollouts, weights_key

__all__ = ["NAME", "OPPOSITE_SENSE", "SAME_SENSE", "SHORT", "SMALL", "STATE_NAMES", "Fig5Config",
           "bootstrap_sense", "dsa_matrix", "inputs_key", "offdiag_mean", "pair_value", "rollouts",
           "select_states", "sense_contrast"]

log = logging.getLogger(__name__)
NAME = "fig5"
SHORT = {"FullReach": "Reach", "FullCircleClk": "CW", "FullCircleCClk": "CCW", "Figure8": "F8",
         "Figure8Inv": "F8Inv"}
#: the paper's pairs for the rotational-sense claim (§4.3) and their paper_numbers ids
SAME_SENSE = (("FullCircleClk", "Figure8Inv", "dsa_student_circlecw_figure8inv"),
              ("FullCircleCClk", "FullReach", "dsa_student_circleccw_reach"))
OPPOSITE_SENSE = (("FullCircleClk", "FullCircleCClk", "dsa_student_circlecw_circleccw"),
                  ("FullCircleCClk", "Figure8Inv", "dsa_student_circleccw_figure8inv"))
STATE_NAMES = {"hidden": "h~_t (readout's state)", "core": "h_t (core)", "rates": "rates softplus(x)",
               "preactivation": "pre-activation x"}
EPOCHS = ("movement", "extension", "retraction", "trial")
def dsa_threads() -> int:
    """Threads for Figure 5's DSA: the cores this process may use. Not BLAS's limit, which
    ``make_all`` sets to one a process: each fit and alignment runs on one BLAS thread anyway, so
    the numbers do not depend on it, and a second thread uses the core that another figure's
    process leaves idle once it is done."""
    return usable_cores()


#: bootstrap resamples per DSA call: 8 systems of 128 x 200 x 256 float64 (about 0.4 GB) at a time
BOOT_CHUNK = 2


@dataclass(frozen=True)
class Fig5Config:
    """Parameters of Figure 5 (see :mod:`figures.fig5_dsa_subspaces` for why these values).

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
    epoch: str = "movement"  # "movement", "extension", "retraction" or "trial"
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

    def conditions(self) -> RolloutConditions:
        """The trials the rollouts are made on."""
        return RolloutConditions(tasks=self.tasks, n_directions=self.n_directions, repeats=self.repeats,
                                 delay_steps=self.delay_steps, movement_steps=self.movement_steps,
                                 noise=self.noise, seed=self.seed)

    def rollout_key(self) -> dict[str, Any]:
        """What the rollouts depend on (besides the weights)."""
        return self.conditions().key()

    def dsa_key(self) -> dict[str, Any]:
        """What a DSA matrix depends on besides its rollouts."""
        return dict(m_teacher=self.m_teacher, m_student=self.m_student, n_delays=self.n_delays,
                    rank=self.rank, score_method=self.score_method, epoch=self.epoch,
                    teacher_state=self.teacher_state, student_state=self.student_state)


#: a few trials of the shipped models and a short DSA protocol, for examples (seconds)
SMALL = Fig5Config(n_directions=2, repeats=2, n_delays=10, rank=20, n_boot=2, chance_samples=200)


def rollouts(config: Fig5Config = Fig5Config(), cache_dir: Path | None = CACHE_DIR,
             refresh: bool = False, student_folder: Path | None = None) -> tuple[xr.Dataset, xr.Dataset]:
    """The shipped teacher's and student's (or ``student_folder``'s shipped student's) rollouts of
    Figure 5, cached as netCDF (:func:`figures.rollout_cache.shipped_rollouts`).

    Keyed by the conditions and both models' weight hashes. The student's dataset keeps only
    ``hidden`` (``h~_t``), ``core`` (``h_t``) and the small variables.

    Parameters
    ----------
    config : Fig5Config
    cache_dir : Path, optional
        ``None``: neither read nor write a cache.
    refresh : bool
        Roll out again and overwrite the cache.
    student_folder : Path, optional
        A shipped student's folder (default ``data/student``).

    Returns
    -------
    (xarray.Dataset, xarray.Dataset)
        Teacher and student, dims (task, condition, repeat, time, unit), with the ``epoch`` coordinate.

    Examples
    --------
    >>> teacher, student = rollouts(SMALL)
    >>> teacher["hidden"].shape, list(student.data_vars)[:2]
    ((5, 2, 2, 301, 256), ['hidden', 'core'])
    """
    return shipped_rollouts(config.conditions(), NAME, cache_dir, refresh, student_folder)


def select_states(ds: xr.Dataset, network: str, config: Fig5Config) -> xr.DataArray:
    """The states Figure 5 analyses: (task, condition, repeat, time, unit), float64.

    ``config.epoch``: "movement" (the samples the rollouts' ``epoch`` coordinate marks
    "movement": those after the go cue), "extension" and "retraction" (its first and second half:
    Lazzari et al.'s split of the full tasks), or "trial" (every sample but the reset, sample 0,
    where every network's state is 0). The teacher's ``teacher_state``: "rates" (``hidden``) or
    "preactivation" (``x = softplus^-1(h)``); the student's ``student_state``: "hidden" or "core".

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
    if config.epoch not in EPOCHS:
        raise ValueError(f"epoch: expected 'movement', 'extension', 'retraction' or 'trial', got "
                         f"{config.epoch!r}")
    if config.epoch == "trial":
        keep = np.arange(ds.sizes[dims.TIME]) >= 1
    else:
        if "epoch" not in ds.coords:
            raise ValueError(f"{network}: the rollouts have no 'epoch' coordinate on time, which the "
                             f"{config.epoch!r} epoch is chosen by (figures.fig5_analysis.rollouts gives one)")
        keep = np.asarray(ds["epoch"].values == "movement")
        if config.epoch != "movement":
            idx = np.flatnonzero(keep)
            half = idx[: idx.size // 2] if config.epoch == "extension" else idx[idx.size // 2:]
            keep = np.zeros_like(keep)
            keep[half] = True
    out = da.isel({dims.TIME: np.flatnonzero(keep)}).transpose(
        dims.TASK, dims.CONDITION, dims.REPEAT, dims.TIME, dims.UNIT).astype(np.float64)
    if not np.isfinite(out.values).all():
        raise ValueError(f"{network}: the selected states are not all finite (epoch "
                         f"{config.epoch!r} covers padded samples?)")
    return out


def inputs_key(teacher: xr.Dataset, student: xr.Dataset, config: Fig5Config) -> dict[str, Any]:
    """What a DSA matrix of Figure 5 was computed from: weights, conditions, DSA parameters.

    Examples
    --------
    >>> sorted(inputs_key(xr.Dataset(), xr.Dataset(), SMALL))[:3]
    ['delay_steps', 'epoch', 'm_student']
    """
    return dict(**weights_key(teacher, student), **config.rollout_key(), **config.dsa_key())


def offdiag_mean(M: xr.DataArray | np.ndarray) -> float:
    """Mean over the off-diagonal entries (all ordered pairs) of a square matrix.

    Examples
    --------
    >>> offdiag_mean(np.array([[0.0, 1.0], [3.0, 0.0]]))
    2.0
    """
    M = np.asarray(M, dtype=float)
    return float(M[~np.eye(M.shape[0], dtype=bool)].mean())


def dsa_matrix(states: xr.DataArray, m: int, config: Fig5Config, backend: str = "cabra",
               progress: bool = False) -> xr.DataArray:
    """DSA between the tasks of ``states`` under the config's protocol, each task PCA-reduced to ``m``
    (:func:`cabra_analysis.dsa.compare`; ``backend="dsa-metric"`` for the package's own solver).

    Examples
    --------
    >>> from cabra_analysis.rollouts import synthetic_rollouts
    >>> x = synthetic_rollouts(n_tasks=2, n_time=12, n_units=6)["hidden"].astype(float)
    >>> dsa_matrix(x, 3, Fig5Config(n_delays=3, rank=6)).dims
    ('task', 'task_other')
    """
    return dsa.compare(states, n_delays=config.n_delays, rank=config.rank, n_components=m,
                       score_method=config.score_method, backend=backend, progress=progress,
                       n_jobs=dsa_threads() if backend == "cabra" else None)


def pair_value(M: xr.DataArray, a: str, b: str) -> float:
    """The entry of a task x task matrix for tasks ``a`` (row) and ``b`` (column).

    Examples
    --------
    >>> M = xr.DataArray([[0.0, 1.0], [2.0, 0.0]], dims=("task", "task_other"),
    ...                  coords={"task": ["A", "B"], "task_other": ["A", "B"]})
    >>> pair_value(M, "B", "A")
    2.0
    """
    return float(M.sel({dims.TASK: a, dims.other(dims.TASK): b}))


def sense_contrast(M: xr.DataArray) -> dict[str, float]:
    """Same-sense and opposite-sense means of the paper's pairs, and their difference.

    Examples
    --------
    >>> tasks = Fig5Config().tasks
    >>> M = xr.DataArray(np.ones((5, 5)), dims=("task", "task_other"),
    ...                  coords={"task": list(tasks), "task_other": list(tasks)})
    >>> sense_contrast(M)["difference"]
    0.0
    """
    same = float(np.mean([pair_value(M, a, b) for a, b, _ in SAME_SENSE]))
    opp = float(np.mean([pair_value(M, a, b) for a, b, _ in OPPOSITE_SENSE]))
    return dict(same=same, opposite=opp, difference=opp - same,
                max_same=max(pair_value(M, a, b) for a, b, _ in SAME_SENSE),
                min_opposite=min(pair_value(M, a, b) for a, b, _ in OPPOSITE_SENSE))


def bootstrap_sense(states: xr.DataArray, m: int, config: Fig5Config) -> xr.Dataset:
    """The rotational-sense pairs' DSA over bootstrap resamples of each task's trials.

    Each resample draws, for each of the four tasks the pairs name, ``trials_per_task`` of its
    trials with replacement (seeded by ``config.boot_seed``), PCA-reduces and fits each task,
    and scores the four pairs with the exact solver, through :func:`cabra_analysis.dsa.compare`
    as the figure's matrices are (each fit and alignment on one BLAS thread, spread over the
    threads BLAS may use), :data:`BOOT_CHUNK` resamples a call.

    Returns
    -------
    xarray.Dataset
        ``pairs`` (bootstrap, pair) and ``difference`` (bootstrap): opposite minus same mean.

    Examples
    --------
    >>> from cabra_analysis.rollouts import synthetic_rollouts
    >>> ds = synthetic_rollouts(n_tasks=5, n_time=12, n_units=6).assign_coords(task=list(Fig5Config().tasks))
    >>> boot = bootstrap_sense(ds["hidden"].astype(float), 3, Fig5Config(n_delays=3, rank=6, n_boot=2))
    >>> boot["pairs"].dims, boot["pairs"].shape
    (('bootstrap', 'pair'), (2, 4))
    """
    tasks = sorted({t for a, b, _ in SAME_SENSE + OPPOSITE_SENSE for t in (a, b)},
                   key=list(states[dims.TASK].values).index)
    trials = states.stack({dims.TRIAL: (dims.CONDITION, dims.REPEAT)}).transpose(
        dims.TASK, dims.TRIAL, dims.TIME, dims.UNIT)
    rng = np.random.default_rng(config.boot_seed)
    sense_pairs = SAME_SENSE + OPPOSITE_SENSE
    names = [f"{SHORT.get(a, a)}-{SHORT.get(b, b)}" for a, b, _ in sense_pairs]
    n = trials.sizes[dims.TRIAL]
    draws = [{t: rng.integers(0, n, n) for t in tasks} for _ in range(config.n_boot)]  # in the old order
    values = np.empty((config.n_boot, len(names)))
    # resamples in chunks, so that both threads stay busy while a chunk's copies stay small
    for start in range(0, config.n_boot, BOOT_CHUNK):
        chunk = range(start, min(start + BOOT_CHUNK, config.n_boot))
        systems = {f"{k}:{t}": trials.sel({dims.TASK: t}).values[draws[k][t]] for k in chunk for t in tasks}
        D = dsa.compare(systems, n_delays=config.n_delays, rank=config.rank, n_components=m,
                        score_method=config.score_method, progress=False, n_jobs=dsa_threads(),
                        pairs=[(f"{k}:{a}", f"{k}:{b}") for k in chunk for a, b, _ in sense_pairs])
        for k in chunk:
            values[k] = [float(D.sel({dims.TASK: f"{k}:{a}", dims.other(dims.TASK): f"{k}:{b}"}))
                         for a, b, _ in sense_pairs]
        log.debug("fig5: bootstrap %d/%d", chunk[-1] + 1, config.n_boot)
    pairs = xr.DataArray(values, dims=(dims.BOOTSTRAP, "pair"), coords={"pair": names})
    ns = len(SAME_SENSE)
    diff = pairs.isel(pair=slice(ns, None)).mean("pair") - pairs.isel(pair=slice(0, ns)).mean("pair")
    return xr.Dataset({"pairs": pairs, "difference": diff},
                      attrs=dict(method="bootstrap over trials", n_boot=config.n_boot,
                                 seed=config.boot_seed))
