"""The task suite: teacher tasks, compound trials, out-of-distribution targets.

The tasks are those of Lazzari et al. (2025). Each is a row of data in ``TASKS``: a name, a rule
index, whether it is a half (out) or full (out and back) movement, and a path function that gives
the hand path of ``T`` samples in the reach frame (start at the origin, reach target at
``(0.25, 0)`` m, positive ``y`` to the left of the reach direction). A trial rotates that path by
its direction ``phi`` and starts it at the home position ``x0 = fingertip(START_POSTURE)``.

Time line of one trial of ``L = 50 + D + T`` steps ``t = 0 .. L-1`` (``D`` delay, ``T`` movement)::

    stable [0, 25)   delay [25, 25+D)   movement [25+D, 25+D+T)   hold [25+D+T, L)

- speed input: 0 before step 25, then ``1 - T/150`` (half tasks) or ``1 - T/300`` (full tasks);
- go cue: 0 before step ``25 + D``, then 1;
- visual target: 0 before step 25, then held at the path's last point (half tasks) or at the path
  point of index ``T/2``, the turn point (full tasks);
- rule: the task's one-hot, constant.

The loss target has ``L + 1`` samples: the home position at reset (sample 0), then after step
``t`` (sample ``t + 1``) the home position before the movement, the path during it and the path's
last point during the hold. In Lazzari's loop the network reads the reset observation at step 0
and at step ``k >= 1`` the observation built at step ``k - 1``; ``TrialBatch.inputs_as_read``
applies that one-step lag to the task inputs.

Example
-------
>>> batch = make_batch("Figure8", movement_steps=200, delay_steps=50, directions=[0.0, 1.0])
>>> batch.task_inputs.shape, batch.target.shape, batch.midpoint
(torch.Size([2, 300, 14]), torch.Size([2, 301, 2]), 175)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

import numpy as np
import torch

from cabra_models.plant.arm import START_POSTURE, fingertip

__all__ = [
    "COMPOUND_STEPS", "CUE_SLICE", "DELAYS", "FULL_TASKS", "GO_COLUMN", "HOLD_STEPS", "N_CUES", "N_RULES",
    "N_TASK_INPUTS", "OOD_SEGMENT_STEPS", "RULE_SLICE", "SPEED_COLUMN", "TARGET_SLICE", "TASK_INPUT_NAMES",
    "OOD_TARGETS", "REACH_RADIUS", "STABLE_STEPS", "TASKS", "TASK_NAMES", "X0", "TaskSpec",
    "TrialBatch", "compound_batch", "direction_grid", "eval_batches", "get_task", "make_batch",
    "ood_batch", "ood_path", "sample_training_batch", "task_probabilities",
]

STABLE_STEPS = 25
HOLD_STEPS = 25
DELAYS = (25, 50, 75)
REACH_RADIUS = 0.25  # m, home to reach target
COMPOUND_STEPS = 200  # the student's movement: 100 steps out, 100 back
OOD_SEGMENT_STEPS = 50
#: Columns of a trial's task inputs (B, L, 14): the rule one-hot, then the cues that every
#: network reads (the student's decoder reads the cues only, never the rule)
N_RULES = 10
RULE_SLICE = slice(0, N_RULES)
SPEED_COLUMN, GO_COLUMN = N_RULES, N_RULES + 1
TARGET_SLICE = slice(N_RULES + 2, N_RULES + 4)  # the visual target (x, y)
CUE_SLICE = slice(N_RULES, N_RULES + 4)  # speed, go cue, visual target (2)
N_CUES = CUE_SLICE.stop - CUE_SLICE.start
N_TASK_INPUTS = N_RULES + N_CUES
TASK_INPUT_NAMES = tuple([f"rule{k}" for k in range(N_RULES)] + ["speed", "go", "target_x", "target_y"])
X0 = fingertip(np.asarray(START_POSTURE))  # (2,) home position, ~(-0.244, 0.299) m


# ---- paths in the reach frame: (T,) samples -> (T, 2) ---------------------------------------
def _s(n: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, n)


def _arc(th: np.ndarray) -> np.ndarray:
    """Points on the circle of radius 0.125 about (0.125, 0), at angles ``th``."""
    return 0.125 * np.stack([np.cos(th) + 1.0, np.sin(th)], axis=-1)


def _reach(n):
    return np.stack([REACH_RADIUS * _s(n), np.zeros(n)], axis=-1)


def _wave(sign):
    def path(n):
        return np.stack([REACH_RADIUS * _s(n), sign * 0.125 * np.sin(2 * np.pi * _s(n))], axis=-1)
    return path


def _half_circle(sign):  # sign +1: clockwise, over the left; -1: counter-clockwise, over the right
    return lambda n: _arc(np.pi * (1.0 - sign * _s(n)))


def _full_circle(sign):
    return lambda n: _arc(np.pi * (1.0 - 2.0 * sign * _s(n)))


def _full_reach(n):
    out = _reach(n // 2)
    return np.concatenate([out, out[::-1]])  # the turn point is repeated


def _figure8(sign):
    def path(n):
        s = _s(n // 2)
        y = sign * 0.125 * np.sin(2 * np.pi * s)
        back = np.stack([REACH_RADIUS * (1.0 - s), y], axis=-1)
        return np.concatenate([_wave(sign)(n // 2), back])  # the turn point is repeated
    return path


@dataclass(frozen=True)
class TaskSpec:
    """One teacher task: its name, rule index (0-9), half or full movement and path function."""

    name: str
    rule: int
    full: bool
    path: Callable[[int], np.ndarray]  # T -> (T, 2) in the reach frame

    @property
    def speed_denominator(self) -> int:
        return 300 if self.full else 150

    def movement_steps(self, split: str = "train") -> tuple[int, ...]:
        """The movement durations T of the ``"train"`` or ``"test"`` conditions."""
        step = {"train": 20, "test": 10}[_check_split(split)]
        k = 2 if self.full else 1
        return tuple(range(50 * k, 150 * k, step * k))


TASKS: tuple[TaskSpec, ...] = (
    TaskSpec("HalfReach", 0, False, _reach),
    TaskSpec("HalfCircleClk", 1, False, _half_circle(+1)),
    TaskSpec("HalfCircleCClk", 2, False, _half_circle(-1)),
    TaskSpec("Sinusoid", 3, False, _wave(+1)),
    TaskSpec("SinusoidInv", 4, False, _wave(-1)),
    TaskSpec("FullReach", 5, True, _full_reach),
    TaskSpec("FullCircleClk", 6, True, _full_circle(+1)),
    TaskSpec("FullCircleCClk", 7, True, _full_circle(-1)),
    TaskSpec("Figure8", 8, True, _figure8(+1)),
    TaskSpec("Figure8Inv", 9, True, _figure8(-1)),
)
TASK_NAMES: tuple[str, ...] = tuple(t.name for t in TASKS)
FULL_TASKS: tuple[str, ...] = tuple(t.name for t in TASKS if t.full)


# ---- the two out-of-distribution targets: four 50-sample segments each ---------------------
# Each segment has both its ends, so the join samples repeat (like the turn point of FullReach).
_SEGMENTS: dict[str, Callable[[int], np.ndarray]] = {
    "straight_out": _reach,                                  # = HalfReach
    "straight_back": lambda n: _reach(n)[::-1],              # = HalfReach reversed
    "clk_out": _half_circle(+1),                             # = HalfCircleClk, left side
    "clk_back": lambda n: _arc(-np.pi * _s(n)),              # 2nd half of FullCircleClk, right side
    "cclk_back": lambda n: _arc(np.pi * _s(n)),              # 2nd half of FullCircleCClk, left side
    "fig8_out": _wave(+1),                                   # 1st half of Figure8
    "fig8inv_out": _wave(-1),                                # 1st half of Figure8Inv
}
OOD_TARGETS: dict[str, tuple[str, ...]] = {
    "two_petal": ("straight_out", "clk_back", "clk_out", "straight_back"),
    "butterfly": ("fig8_out", "clk_back", "fig8inv_out", "cclk_back"),
}


# ---- input checks ---------------------------------------------------------------------------
def get_task(task: str | TaskSpec) -> TaskSpec:
    """The ``TaskSpec`` of a task name; raises ``KeyError`` listing the valid names."""
    if isinstance(task, TaskSpec):
        return task
    for spec in TASKS:
        if spec.name == task:
            return spec
    raise KeyError(f"unknown task {task!r}; expected one of {', '.join(TASK_NAMES)}")


def _check_split(split: str) -> str:
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    return split


def _check_int(name: str, value, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if value < low or (high is not None and value > high):
        bounds = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be {bounds}, got {value}")
    return int(value)


def _check_dtype(dtype) -> torch.dtype:
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise TypeError(f"dtype must be a floating torch dtype such as torch.float32, "
                        f"got {dtype!r}")
    return dtype


def _check_movement_steps(spec: TaskSpec, steps) -> int:
    # the speed input 1 - T/denominator must stay positive; full tasks need an even T (T/2 out)
    steps = _check_int(f"movement_steps of {spec.name}", steps, 2, spec.speed_denominator - 1)
    if spec.full and steps % 2:
        raise ValueError(f"movement_steps of full task {spec.name} must be even (T/2 out, T/2 "
                         f"back), got {steps}")
    return steps


def _check_directions(directions, batch_size) -> np.ndarray:
    if isinstance(directions, torch.Tensor):
        directions = directions.detach().cpu().numpy()
    phi = np.asarray(directions, dtype=np.float64)
    if phi.ndim != 1 or phi.size == 0:
        raise ValueError(f"directions must be a non-empty 1-D sequence of radians, got shape "
                         f"{phi.shape}")
    bad = ~np.isfinite(phi) | (phi < 0) | (phi >= 2 * np.pi)
    if bad.any():
        raise ValueError(f"directions must be radians in [0, 2 pi), got {phi[bad][:4].tolist()} "
                         f"(degrees passed by mistake?)")
    if batch_size is not None and batch_size != phi.size:
        raise ValueError(f"batch_size {batch_size} disagrees with {phi.size} directions")
    return phi


def direction_grid(split: str = "train") -> np.ndarray:
    """The reach directions in radians: 16 for ``"train"``, 32 for ``"test"`` (float32 values).

    Example
    -------
    >>> direction_grid("test").shape
    (32,)
    """
    n = {"train": 16, "test": 32}[_check_split(split)]
    return np.linspace(0, 2 * np.pi, n + 1, dtype=np.float32)[:-1].astype(np.float64)


# ---- trials ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrialBatch:
    """A batch of trials of one task, one delay ``D`` and one movement duration ``T``.

    ``L = 50 + D + T`` steps. ``rule`` is -1 for the out-of-distribution targets, whose rule
    inputs are zero (the transfer policy supplies them).
    """

    task: str
    task_inputs: torch.Tensor  # (B, L, 14): rule one-hot (10), speed, go cue, visual target (2)
    target: torch.Tensor  # (B, L+1, 2): hand target at reset, then after each step
    path: torch.Tensor  # (B, T, 2): the movement path, target[:, D+26 : D+26+T]
    rule: torch.Tensor  # (B,) int64
    direction: torch.Tensor  # (B,) radians
    movement_steps: int  # T
    delay_steps: int  # D
    full: bool

    @property
    def n_steps(self) -> int:
        """L, the number of steps."""
        return self.task_inputs.shape[1]

    @property
    def go_step(self) -> int:
        """The step the go cue comes on, which is also the first movement step: 25 + D."""
        return STABLE_STEPS + self.delay_steps

    @property
    def epoch_bounds(self) -> dict[str, tuple[int, int]]:
        """Half-open step ranges of the four epochs."""
        go, end = self.go_step, self.go_step + self.movement_steps
        return {"stable": (0, STABLE_STEPS), "delay": (STABLE_STEPS, go),
                "movement": (go, end), "hold": (end, self.n_steps)}

    @property
    def speed(self) -> float:
        """The speed input after step 25: 1 - T/150 (half) or 1 - T/300 (full)."""
        return 1.0 - self.movement_steps / (300 if self.full else 150)

    @property
    def midpoint(self) -> int | None:
        """Full movements: the step of path index T/2 (first return sample); None for half ones."""
        return self.go_step + self.movement_steps // 2 if self.full else None

    @property
    def inputs_as_read(self) -> torch.Tensor:
        """(B, L, 14) task inputs as the network reads them: row max(k-1, 0) at step k."""
        return torch.cat([self.task_inputs[:, :1], self.task_inputs[:, :-1]], dim=1)


def _trial(name, rule, full, local_path, visual_index, phi, movement_steps, delay_steps,
           dtype) -> TrialBatch:
    """Rotate ``local_path`` (T, 2) to each direction and lay out the inputs and the target."""
    c, s = np.cos(phi), np.sin(phi)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (B, 2, 2)
    path = X0 + np.einsum("bij,tj->bti", rot, local_path)  # (B, T, 2)
    B, T, D = phi.size, movement_steps, delay_steps
    go, L = STABLE_STEPS + D, 2 * STABLE_STEPS + D + T
    visual = path[:, visual_index]  # (B, 2)

    inputs = np.zeros((B, L, N_TASK_INPUTS))
    if rule >= 0:
        inputs[:, :, rule] = 1.0
    inputs[:, STABLE_STEPS:, SPEED_COLUMN] = 1.0 - T / (300 if full else 150)
    inputs[:, go:, GO_COLUMN] = 1.0
    inputs[:, STABLE_STEPS:, TARGET_SLICE] = visual[:, None]
    target = np.concatenate([np.repeat(path[:, :1], go + 1, 1), path,
                             np.repeat(path[:, -1:], HOLD_STEPS, 1)], axis=1)  # (B, L+1, 2)
    as_t = lambda a: torch.as_tensor(a, dtype=dtype)  # noqa: E731
    return TrialBatch(name, as_t(inputs), as_t(target), as_t(path),
                      torch.full((B,), rule, dtype=torch.int64), as_t(phi), T, D, full)


def make_batch(task: str | TaskSpec, batch_size: int | None = None, *, movement_steps: int,
               delay_steps: int, directions: Sequence[float] | None = None, split: str = "train",
               seed: int | np.random.Generator | None = None,
               dtype: torch.dtype = torch.float32) -> TrialBatch:
    """Trials of one task with one movement duration ``T`` and delay ``D``.

    Parameters
    ----------
    task : a name in ``TASK_NAMES`` or a ``TaskSpec``.
    batch_size : number of trials; needed only when ``directions`` is None.
    movement_steps, delay_steps : T in [2, 149] (half) or even in [2, 298] (full); D >= 1.
    directions : (B,) radians in [0, 2 pi); None draws ``batch_size`` of the ``split`` grid
        (with replacement, as Lazzari's sampler) from ``seed``.

    Example
    -------
    >>> b = make_batch("HalfReach", 4, movement_steps=90, delay_steps=25, seed=0)
    >>> b.task_inputs.shape, b.target.shape, b.path.shape
    (torch.Size([4, 165, 14]), torch.Size([4, 166, 2]), torch.Size([4, 90, 2]))
    """
    spec = get_task(task)
    T = _check_movement_steps(spec, movement_steps)
    D = _check_int("delay_steps", delay_steps, 1)
    if directions is None:
        B = _check_int("batch_size", batch_size, 1)
        grid = direction_grid(split)
        directions = grid[np.random.default_rng(seed).integers(0, grid.size, B)]
    phi = _check_directions(directions, batch_size)
    visual_index = T // 2 if spec.full else -1  # the turn point, or the last point
    return _trial(spec.name, spec.rule, spec.full, spec.path(T), visual_index, phi, T, D,
                  _check_dtype(dtype))


def task_probabilities(task_weights: Sequence[float]) -> np.ndarray:
    """Sampling probabilities from ``task_weights``, one non-negative weight per task of ``TASKS``.

    Example
    -------
    >>> task_probabilities([1, 1] + [0] * 8)[:3]
    array([0.5, 0.5, 0. ])
    """
    w = np.asarray(task_weights, dtype=np.float64)
    if w.shape != (len(TASKS),) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"task_weights must be {len(TASKS)} non-negative finite numbers with a positive "
                         f"sum, got {task_weights!r}")
    return w / w.sum()


def sample_training_batch(seed: int | np.random.Generator | None, batch_size: int = 32,
                          split: str = "train", dtype: torch.dtype = torch.float32,
                          task_weights: Sequence[float] | None = None) -> TrialBatch:
    """One batch of the teacher's training mix.

    A uniformly drawn task (or drawn with probabilities ``task_weights``, one per task of
    ``TASKS``), delay from ``DELAYS`` and T from the task's ``split`` durations, and
    ``batch_size`` directions drawn with replacement from the ``split`` grid. Pass one
    ``np.random.Generator`` across calls for a stream of batches.

    Example
    -------
    >>> rng = np.random.default_rng(0)
    >>> b = sample_training_batch(rng)
    >>> b.task_inputs.shape[0], b.delay_steps in DELAYS
    (32, True)
    """
    rng = np.random.default_rng(seed)
    if task_weights is None:
        spec = TASKS[rng.integers(len(TASKS))]
    else:
        spec = TASKS[rng.choice(len(TASKS), p=task_probabilities(task_weights))]
    durations = spec.movement_steps(split)
    return make_batch(spec, batch_size, movement_steps=durations[rng.integers(len(durations))],
                      delay_steps=DELAYS[rng.integers(len(DELAYS))], split=split, seed=rng,
                      dtype=dtype)


def eval_batches(tasks: Sequence[str] = TASK_NAMES, *, delay_steps: int | None = None,
                 seed: int | np.random.Generator | None = None,
                 dtype: torch.dtype = torch.float32) -> Iterator[TrialBatch]:
    """The test conditions: for each task its 10 test durations, each a batch of 32 directions.

    ``delay_steps`` None draws each batch's delay from ``DELAYS`` with ``seed``, as Lazzari's eval.

    Example
    -------
    >>> len(list(eval_batches(["HalfReach"], delay_steps=50)))
    10
    """
    rng = np.random.default_rng(seed)
    for name in tasks:
        spec = get_task(name)
        for T in spec.movement_steps("test"):
            D = DELAYS[rng.integers(len(DELAYS))] if delay_steps is None else delay_steps
            yield make_batch(spec, movement_steps=T, delay_steps=D,
                             directions=direction_grid("test"), dtype=dtype)


def compound_batch(task: str, batch_size: int | None = 32, *, delay_steps: int | None = None,
                   directions: Sequence[float] | None = None,
                   seed: int | np.random.Generator | None = None,
                   dtype: torch.dtype = torch.float32) -> TrialBatch:
    """The student's compound trials: a full task with a 200-step movement (100 out, 100 back).

    ``delay_steps`` None draws one from ``DELAYS``; ``directions`` None draws ``batch_size`` of
    the 16 training directions; both from ``seed``. ``TrialBatch.midpoint`` is the first return
    step.

    Example
    -------
    >>> compound_batch("FullReach", 8, delay_steps=25, seed=1).midpoint
    150
    """
    spec = get_task(task)
    if not spec.full:
        raise ValueError(f"compound trials are the full tasks {', '.join(FULL_TASKS)}; "
                         f"got {task!r}")
    rng = np.random.default_rng(seed)
    D = DELAYS[rng.integers(len(DELAYS))] if delay_steps is None else delay_steps
    return make_batch(spec, batch_size, movement_steps=COMPOUND_STEPS, delay_steps=D,
                      directions=directions, seed=rng, dtype=dtype)


def ood_path(name: str) -> np.ndarray:
    """(200, 2) reach-frame path of an out-of-distribution target: four 50-sample segments.

    ``"two_petal"``: straight extension (HalfReach), clockwise retraction (the return half of
    FullCircleClk, over the right of the reach line: ``0.125 (cos th + 1, sin th)``,
    ``th = -pi s``), clockwise extension (HalfCircleClk, over the left), straight retraction
    (HalfReach reversed); the two petals lie on either side of the reach line.
    ``"butterfly"``: Figure8 extension ``(0.25 s, 0.125 sin 2 pi s)``, the same clockwise
    retraction, Figure8Inv extension ``(0.25 s, -0.125 sin 2 pi s)``, counter-clockwise retraction
    (the return half of FullCircleCClk, over the left: ``th = pi s``). Here ``s = i / 49``, so
    every segment holds both ends and the pieces join at home and at the target (join samples
    repeat). Segment k covers path indices ``[50 k, 50 k + 50)``.

    Example
    -------
    >>> (ood_path("two_petal")[[0, 49, 99, 149, 199]].round(3) + 0.0).tolist()
    [[0.0, 0.0], [0.25, 0.0], [0.0, 0.0], [0.25, 0.0], [0.0, 0.0]]
    """
    if name not in OOD_TARGETS:
        raise KeyError(f"unknown out-of-distribution target {name!r}; expected one of "
                       f"{', '.join(OOD_TARGETS)}")
    return np.concatenate([_SEGMENTS[seg](OOD_SEGMENT_STEPS) for seg in OOD_TARGETS[name]])


def ood_batch(name: str, directions: Sequence[float], *, delay_steps: int = 50,
              dtype: torch.dtype = torch.float32) -> TrialBatch:
    """Trials whose movement follows an out-of-distribution target (200 steps), one per direction.

    The inputs are those of a full task with T = 200 (speed 1/3, go cue at 25 + D), with zero rule
    inputs (``rule`` = -1) and the visual target at the reach target ``x0 + 0.25 (cos, sin)``.

    Example
    -------
    >>> import math
    >>> ood_batch("butterfly", [math.pi / 2]).target.shape
    torch.Size([1, 301, 2])
    """
    local = ood_path(name)
    phi = _check_directions(directions, None)
    D = _check_int("delay_steps", delay_steps, 1)
    return _trial(name, -1, True, local, OOD_SEGMENT_STEPS - 1, phi, local.shape[0], D,
                  _check_dtype(dtype))
