r"""The shipped networks' rollouts, cached as netCDF, and the provenance of what is computed from them.

Contract
--------
:func:`shipped_rollouts`
    The shipped teacher's and a shipped student's closed-loop rollouts on the same trials
    (:class:`RolloutConditions`: tasks, directions, noise repeats, delay, movement, noise seed),
    in :mod:`cabra_analysis.rollouts`' schema. Each network's dataset is cached in
    ``cache_dir/<name>-rollouts-<network>-<hash>.nc``, the hash over the conditions and both
    models' weight hashes: new weights or new conditions, a new file. Both datasets come back with
    the trials' ``epoch`` coordinate on ``time`` (which samples are the stable, delay, movement and
    hold epochs): the student's rollouts carry it, and the teacher's, rolled out on the same trials,
    are given the same one once their time axes are checked to agree.
Provenance
    A result computed from rollouts says what from: :func:`weights_key` (both models' weight
    hashes, from the rollouts' attrs), :func:`inputs_hash` (sha256 of a key's JSON) and
    :func:`fingerprint` (per task: mean, standard deviation and mean ``|x|`` of the analysed
    states, which tells other rollouts from the same weights and conditions apart). A stored result
    whose provenance is not that of the inputs at hand is refused with :class:`StaleInput`.

Examples
--------
>>> RolloutConditions(tasks=("FullReach",), n_directions=2, repeats=1).key()["tasks"]
['FullReach']
>>> len(inputs_hash({"a": 1}))
64
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import xarray as xr

from cabra_analysis import dims
from cabra_analysis.rollouts import load_rollouts, save_rollouts
from cabra_models.experiments.rollout import student_rollouts, teacher_rollouts
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.persistence.zoo import load_student, load_teacher
from cabra_models.plant.tasks import direction_grid
from cabra_models.runtime import torch_settings
from figures.paths import CACHE_DIR, DATA_DIR, MissingInput, cache_file, load_verified, require, save_verified

__all__ = ["NETWORKS", "STUDENT_VARIABLES", "RolloutConditions", "StaleInput", "fingerprint", "inputs_hash",
           "shipped_rollouts", "weights_key"]

log = logging.getLogger(__name__)
CACHE_VERSION = 1  # bump when shipped_rollouts() changes what it stores for the same key
NETWORKS = ("teacher", "student")
#: what the student's cached rollouts keep (h~_t, h_t and the small variables)
STUDENT_VARIABLES = ("hidden", "core", "hand", "teacher_hand", "target", "excitation")
TEACHER_COMMAND = "python -m cabra_models ship-teacher runs/teacher/best.pt --dest data/teacher"
STUDENT_COMMAND = "python -m cabra_models ship-student runs/student/best.pt --dest data/student"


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
class RolloutConditions:
    """The trials both networks are rolled out on.

    ``n_directions`` evenly spaced reach directions (the 32 test directions when 32), ``repeats``
    trials per direction (noise repeats when ``noise``), one delay; ``movement_steps`` is the
    teacher's movement (the student's compound movement is always 200 steps, and the two
    networks' time axes must agree).

    Examples
    --------
    >>> RolloutConditions(n_directions=4).directions().round(4).tolist()
    [0.0, 1.5708, 3.1416, 4.7124]
    """

    tasks: tuple[str, ...] = ("FullReach", "FullCircleClk", "FullCircleCClk", "Figure8", "Figure8Inv")
    n_directions: int = 32
    repeats: int = 4
    delay_steps: int = 50
    movement_steps: int = 200
    noise: bool = True
    seed: int = 0

    def key(self) -> dict[str, Any]:
        """What the rollouts depend on besides the weights (JSON-serialisable)."""
        return dict(tasks=list(self.tasks), n_directions=self.n_directions, repeats=self.repeats,
                    delay_steps=self.delay_steps, movement_steps=self.movement_steps,
                    noise=self.noise, seed=self.seed)

    def directions(self) -> np.ndarray:
        """The reach directions (rad): the test grid when it has ``n_directions``, else evenly spaced alike."""
        phis = np.asarray(direction_grid("test"), dtype=np.float64)
        if phis.size != self.n_directions:
            phis = np.linspace(0, 2 * np.pi, self.n_directions + 1, dtype=np.float32)[:-1].astype(float)
        return phis


def _rollout_path(name: str, conditions: RolloutConditions, network: str, weights: dict[str, str],
                  cache_dir: Path) -> Path:
    return cache_file(f"{name}-rollouts-{network}", {**conditions.key(), **weights, "version": CACHE_VERSION},
                      cache_dir, ".nc")


def _with_trial_epochs(teacher: xr.Dataset, student: xr.Dataset) -> xr.Dataset:
    """The teacher's rollouts with the student's ``epoch`` coordinate (the same trials)."""
    if "epoch" not in student.coords:
        raise ValueError("the student's rollouts have no 'epoch' coordinate to give the teacher's")
    same = (teacher.sizes[dims.TIME] == student.sizes[dims.TIME]
            and int(teacher.attrs["delay_steps"]) == int(student.attrs["delay_steps"])
            and np.allclose(teacher[dims.TIME].values, student[dims.TIME].values))
    if not same:
        raise ValueError(
            f"the teacher's trials are not the student's: {teacher.sizes[dims.TIME]} vs "
            f"{student.sizes[dims.TIME]} samples, delay {teacher.attrs['delay_steps']} vs "
            f"{student.attrs['delay_steps']} (the student's movement is 200 steps)")
    return teacher.assign_coords(epoch=(dims.TIME, student["epoch"].values))


def shipped_rollouts(conditions: RolloutConditions, name: str, cache_dir: Path | None = CACHE_DIR,
                     refresh: bool = False, student_folder: Path | None = None) -> tuple[xr.Dataset, xr.Dataset]:
    """The shipped teacher's and student's (or ``student_folder``'s shipped student's) rollouts on
    ``conditions``, cached as netCDF under ``name``.

    Parameters
    ----------
    conditions : RolloutConditions
    name : str
        The cache files' stem, e.g. the figure's name.
    cache_dir : Path, optional
        ``None``: neither read nor write a cache.
    refresh : bool
        Roll out again and overwrite the cache.
    student_folder : Path, optional
        A shipped student's folder (default ``data/student``).

    Returns
    -------
    (xarray.Dataset, xarray.Dataset)
        Teacher (``hidden`` = rates ``softplus(x)``) and student (:data:`STUDENT_VARIABLES`), dims
        (task, condition, repeat, time, unit), both with the ``epoch`` coordinate.

    Raises
    ------
    figures.paths.MissingInput
        A shipped model is missing (naming the command that ships it).

    Examples
    --------
    >>> t, s = shipped_rollouts(RolloutConditions(tasks=("FullReach",), n_directions=1, repeats=1),
    ...                         "demo", cache_dir=None)
    >>> int((t["epoch"] == "movement").sum()), bool((t["epoch"] == s["epoch"]).all())
    (200, True)
    """
    require(DATA_DIR / "teacher" / "weights.safetensors", TEACHER_COMMAND)
    folder = Path(student_folder or DATA_DIR / "student")
    require(folder / "weights.safetensors", STUDENT_COMMAND)
    teacher, student = load_teacher(), load_student(folder)
    weights = dict(teacher=weights_hash(teacher), student=weights_hash(student))
    phis = conditions.directions()
    out = []
    for network in NETWORKS:
        path = None if cache_dir is None else _rollout_path(name, conditions, network, weights, cache_dir)
        cached = None if path is None or refresh else load_verified(path, load_rollouts)
        if cached is not None:
            log.debug("%s: rollouts from %s", name, path)
            out.append(cached)
            continue
        t0 = time.perf_counter()
        with torch_settings(threads=1), torch.no_grad():
            if network == "teacher":
                ds = teacher_rollouts(teacher, list(conditions.tasks), directions=phis,
                                      repeats=conditions.repeats, movement_steps=conditions.movement_steps,
                                      delay_steps=conditions.delay_steps, noise=conditions.noise,
                                      seed=conditions.seed)
            else:
                ds = student_rollouts(student, teacher, list(conditions.tasks), directions=phis,
                                      repeats=conditions.repeats, delay_steps=conditions.delay_steps,
                                      noise=conditions.noise, seed=conditions.seed)
                ds = ds[list(STUDENT_VARIABLES)]
        log.info("%s: %s rollouts in %.1f s", name, network, time.perf_counter() - t0)
        if path is not None:
            # uncompressed: zlib made writing this cache take tens of seconds and reading it ten
            save_verified(path, lambda tmp: save_rollouts(ds, tmp, complevel=0))
        out.append(ds)
    teacher_ds, student_ds = out
    return _with_trial_epochs(teacher_ds, student_ds), student_ds


# ---------------------------------------------------------------------------- provenance

def weights_key(teacher: xr.Dataset, student: xr.Dataset) -> dict[str, str]:
    """Both models' weight hashes, from their rollouts' attrs (``"none"`` where absent).

    Examples
    --------
    >>> weights_key(xr.Dataset(attrs={"checkpoint_hash": "a"}), xr.Dataset())["teacher_weights"]
    'a'
    """
    return dict(teacher_weights=str(teacher.attrs.get("checkpoint_hash", "none")),
                student_weights=str(student.attrs.get("checkpoint_hash", "none")),
                student_teacher_weights=str(student.attrs.get("teacher_checkpoint_hash", "none")))


def inputs_hash(key: dict[str, Any]) -> str:
    """sha256 of ``key``'s JSON (sorted keys).

    Examples
    --------
    >>> inputs_hash({"a": 1, "b": 2}) == inputs_hash({"b": 2, "a": 1})
    True
    """
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


def fingerprint(states: xr.DataArray) -> np.ndarray:
    """Per task: mean, standard deviation and mean ``|.|`` of the states, (task, 3).

    Examples
    --------
    >>> x = xr.DataArray(np.ones((2, 3, 4)), dims=("task", "time", "unit"))
    >>> fingerprint(x).tolist()
    [[1.0, 0.0, 1.0], [1.0, 0.0, 1.0]]
    """
    x = states.values.reshape(states.sizes[dims.TASK], -1)
    return np.stack([x.mean(1), x.std(1), np.abs(x).mean(1)], axis=1)
