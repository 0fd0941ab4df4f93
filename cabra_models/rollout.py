"""Closed-loop rollouts of a trained teacher as labelled data: xarray datasets and demonstrations.

* :func:`teacher_rollouts` runs the teacher on chosen tasks, directions and repeats and returns
  a Dataset in :mod:`cabra_analysis.rollouts`' schema (hidden state, hand, target, excitations,
  inputs), deterministic given a seed.
* :func:`record_demonstrations` records what the student learns from: teacher rollouts of the
  five compound tasks with a 200-step movement (observations without the rule, muscle
  commands, hand), reproducible from a seed; :func:`batch_from_demonstrations` makes them the
  student's batches.

All trials of one dataset share the delay (one fixed ``delay_steps``) so that they share a time
axis.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import torch

from cabra_models import __version__
from cabra_models.arm import MUSCLE_NAMES
from cabra_models.checkpoint import weights_hash
from cabra_models.tasks import DELAYS, FULL_TASKS, TrialBatch, compound_batch, direction_grid, make_batch
from cabra_models.student import StudentBatch
from cabra_models.teacher import INPUT_NAMES, OBSERVATION_CUES, OBSERVATION_SLICE, Teacher

__all__ = ["Demonstrations", "batch_from_demonstrations", "group_by_delay", "record_demonstrations",
           "teacher_rollouts"]

def _seeded(seed: int, *keys: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0]))


@torch.no_grad()
def teacher_rollouts(teacher: Teacher, tasks: Sequence[str], *, directions: Sequence[float] | None = None,
                     repeats: int = 1, movement_steps: int | dict[str, int] | None = None,
                     delay_steps: int = 50, noise: bool = True, seed: int = 0):
    """Teacher rollouts as an xarray Dataset (dims task, condition, repeat, time, ...).

    Parameters
    ----------
    tasks : sequence of str
        Task names; tasks of different lengths are padded to the longest with NaN at the end.
    directions : sequence of float, optional
        Reach directions in radians (default the 32 test directions).
    repeats : int
        Trials per task and direction, each with its own noise (``noise=True``).
    movement_steps : int or dict, optional
        Movement duration T per task (default: 100 for half tasks, 200 for full tasks).
    seed : int
        Seeds the noise: same seed, same dataset.

    Example
    -------
    >>> from cabra_models.teacher import TeacherConfig
    >>> ds = teacher_rollouts(Teacher(TeacherConfig(n_hidden=8)), ["HalfReach"], directions=[0.0, 1.0])
    >>> ds["hidden"].dims
    ('task', 'condition', 'repeat', 'time', 'unit')
    """
    import xarray as xr

    from cabra_analysis.rollouts import validate_rollouts
    from cabra_models.tasks import get_task

    phis = np.asarray(direction_grid("test") if directions is None else directions, dtype=np.float64)
    per_task = []
    for k, name in enumerate(tasks):
        spec = get_task(name)
        T = (movement_steps.get(name) if isinstance(movement_steps, dict) else movement_steps) or \
            (200 if spec.full else 100)
        batch = make_batch(spec, movement_steps=T, delay_steps=delay_steps,
                           directions=np.repeat(phis, repeats))
        out = teacher.rollout(batch, noise=noise, generator=_seeded(seed, k))
        per_task.append((batch, out))
    n_time = max(b.n_steps for b, _ in per_task) + 1
    C, R, H = len(phis), repeats, teacher.config.n_hidden

    def pad(x: torch.Tensor, L1: int) -> np.ndarray:  # (C*R, L', d) -> (C, R, n_time, d)
        arr = np.full((C * R, n_time, x.shape[-1]), np.nan, dtype=np.float32)
        arr[:, :L1] = x.numpy()
        return arr.reshape(C, R, n_time, -1)

    fields = {"hidden": [], "hand": [], "target": [], "excitation": [], "inputs": []}
    for batch, out in per_task:
        L1 = batch.n_steps + 1
        nan_row = torch.full((out.excitation.shape[0], 1, 6), float("nan"))
        fields["hidden"].append(pad(out.hidden, L1))
        fields["hand"].append(pad(out.hand, L1))
        fields["target"].append(pad(batch.target, L1))
        # excitation and inputs of step t sit at sample t + 1 (the state they produced / were read before)
        fields["excitation"].append(pad(torch.cat([nan_row, out.excitation], 1), L1))
        fields["inputs"].append(pad(torch.cat([torch.full((out.inputs.shape[0], 1, out.inputs.shape[2]),
                                                          float("nan")), out.inputs], 1), L1))
    lead = ("task", "condition", "repeat", "time")
    ds = xr.Dataset(
        {"hidden": (lead + ("unit",), np.stack(fields["hidden"])),
         "hand": (lead + ("xy",), np.stack(fields["hand"])),
         "target": (lead + ("xy",), np.stack(fields["target"])),
         "excitation": (lead + ("muscle",), np.stack(fields["excitation"])),
         "inputs": (lead + ("input",), np.stack(fields["inputs"]))},
        coords={"task": list(tasks), "condition": np.arange(C), "direction": ("condition", phis),
                "repeat": np.arange(R), "time": np.arange(n_time) * teacher.arm.dt,
                "unit": np.arange(H), "muscle": list(MUSCLE_NAMES), "xy": ["x", "y"],
                "input": list(INPUT_NAMES)},
        attrs={"model": "teacher", "checkpoint_hash": weights_hash(teacher), "seed": int(seed),
               "cabra_version": __version__, "dt": float(teacher.arm.dt), "delay_steps": int(delay_steps),
               "noise": int(noise),
               "time_convention": "sample 0 is the reset; sample t+1 follows step t, whose inputs and "
                                  "excitation are stored at t+1"},
    )
    return validate_rollouts(ds)


@dataclass
class Demonstrations:
    """Teacher demonstrations of one compound task at one delay (all rows share the time axis).

    Shapes (N trials, L = 50 + D + 200 steps)::

        obs         (N, L, 18)  what the teacher read at each step, without the rule:
                                speed, go cue, visual target (2), fingertip (2), lengths (6), velocities (6)
        cues       (N, L, 4)   the task part of obs (speed, go cue, visual target): the decoder's
                                task inputs in closed loop
        excitation  (N, L, 6)   the teacher's muscle commands
        hand        (N, L+1, 2) the teacher's hand, reset sample first
        direction   (N,)        reach direction (rad)
    """

    task: str
    task_index: int  # index into FULL_TASKS
    delay_steps: int
    go_step: int  # first movement step
    midpoint: int  # step at the turn of the movement (the student's boundary prior is centred here)
    obs: torch.Tensor
    cues: torch.Tensor
    excitation: torch.Tensor
    hand: torch.Tensor
    direction: torch.Tensor

    @property
    def n_steps(self) -> int:
        return self.obs.shape[1]


@torch.no_grad()
def record_demonstrations(teacher: Teacher, *, tasks: Sequence[str] = FULL_TASKS,
                          delays: Sequence[int] = DELAYS, directions: Sequence[float] | None = None,
                          repeats: int = 1, noise: bool = False, seed: int = 0) -> dict[tuple[str, int], Demonstrations]:
    """Record the student's demonstrations: the five compound tasks, a 200-step movement each.

    Returns a dict keyed by (task, delay). ``directions`` default to the 16 training directions
    (held-out sets use the 32 test directions); ``repeats`` trials each; deterministic given
    ``seed`` (the teacher's noise, when ``noise=True``).

    Example
    -------
    >>> from cabra_models.teacher import TeacherConfig
    >>> demos = record_demonstrations(Teacher(TeacherConfig(n_hidden=8)), tasks=["FullReach"], delays=[25])
    >>> d = demos["FullReach", 25]
    >>> d.obs.shape, d.hand.shape, d.midpoint
    (torch.Size([16, 275, 18]), torch.Size([16, 276, 2]), 150)
    """
    phis = np.asarray(direction_grid("train") if directions is None else directions, dtype=np.float64)
    out: dict[tuple[str, int], Demonstrations] = {}
    for k, name in enumerate(tasks):
        if name not in FULL_TASKS:
            raise ValueError(f"demonstrations are compound tasks {FULL_TASKS}, got {name!r}")
        for D in delays:
            batch: TrialBatch = compound_batch(name, None, delay_steps=D, directions=np.repeat(phis, repeats))
            roll = teacher.rollout(batch, noise=noise, generator=_seeded(seed, k, D))
            obs = roll.inputs[..., OBSERVATION_SLICE].contiguous()
            out[name, D] = Demonstrations(
                task=name, task_index=FULL_TASKS.index(name), delay_steps=D, go_step=batch.go_step,
                midpoint=batch.midpoint, obs=obs, cues=obs[..., OBSERVATION_CUES].clone(),
                excitation=roll.excitation.contiguous(), hand=roll.hand.contiguous(),
                direction=batch.direction.clone())
    return out


def batch_from_demonstrations(demos, index: np.ndarray | torch.Tensor | None = None) -> StudentBatch:
    """A :class:`~cabra_models.student.StudentBatch` from one :class:`Demonstrations` (or several
    sharing a delay, concatenated), optionally the rows ``index``.

    Example
    -------
    >>> from cabra_models.teacher import TeacherConfig
    >>> demos = record_demonstrations(Teacher(TeacherConfig(n_hidden=8)), tasks=["FullReach"], delays=[25])
    >>> batch_from_demonstrations(demos["FullReach", 25], [0, 3]).obs.shape
    torch.Size([2, 275, 18])
    """
    group = list(demos) if isinstance(demos, (list, tuple)) else [demos]
    if len({d.n_steps for d in group}) != 1:
        raise ValueError(f"demonstrations to batch must share their length, got {sorted({d.n_steps for d in group})}")
    cat = lambda name: torch.cat([getattr(d, name) for d in group], 0)  # noqa: E731
    n = [d.obs.shape[0] for d in group]
    batch = dict(obs=cat("obs"), excitation=cat("excitation"), cues=cat("cues"), hand=cat("hand"),
                 task_index=torch.cat([torch.full((k,), d.task_index, dtype=torch.long) for k, d in zip(n, group)]),
                 midpoint=torch.cat([torch.full((k,), d.midpoint, dtype=torch.long) for k, d in zip(n, group)]))
    if index is not None:
        idx = torch.as_tensor(np.asarray(index), dtype=torch.long)
        batch = {k: v.index_select(0, idx) for k, v in batch.items()}
    return StudentBatch(**batch)


def group_by_delay(demos: Mapping) -> dict[int, list]:
    """Demonstrations keyed by (task, delay) as lists sharing a delay (and so a time axis): delay ->
    [demonstrations in FULL_TASKS order], delays ascending."""
    groups: dict[int, list] = {}
    for (task, D), d in sorted(demos.items(), key=lambda kv: (kv[0][1], FULL_TASKS.index(kv[0][0]))):
        groups.setdefault(D, []).append(d)
    return groups
