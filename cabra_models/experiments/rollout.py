"""Closed-loop rollouts of a trained teacher as labelled data: xarray datasets and demonstrations.

* :func:`teacher_rollouts` runs the teacher on chosen tasks, directions and repeats and returns
  a Dataset in :mod:`cabra_analysis.rollouts`' schema (hidden state, hand, target, excitations,
  inputs), deterministic given a seed.
* :func:`student_rollouts` runs the student on the teacher's demonstrations (the encoder reads
  them, argmax codes and boundary; the decoder runs in closed loop) and returns the same schema
  with the student's core and perturbed states, the active adapter perturbation, the codes, their
  probabilities and the boundary distribution beside the teacher's hand;
  :func:`student_rollouts_from_demonstrations` does it for demonstrations already recorded.
* :func:`record_demonstrations` records what the student learns from: teacher rollouts of the
  five compound tasks with a 200-step movement (observations without the rule, muscle
  commands, hand), reproducible from a seed; :func:`batch_from_demonstrations` makes them the
  student's batches.

All trials of one dataset share the delay (one fixed ``delay_steps``) so that they share a time
axis.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import torch

from cabra_models import __version__
from cabra_models.networks.segmentation import phase_mask_logits
from cabra_models.networks.student import Student, StudentBatch
from cabra_models.networks.teacher import (
    INPUT_NAMES,
    OBSERVATION_CUES,
    OBSERVATION_SLICE,
    Teacher,
)
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.persistence.demonstrations import Demonstrations, check_demonstrations
from cabra_models.plant.arm import MUSCLE_NAMES
from cabra_models.plant.tasks import (
    COMPOUND_STEPS,
    CUE_SLICE,
    DELAYS,
    FULL_TASKS,
    STABLE_STEPS,
    TASK_INPUT_NAMES,
    TrialBatch,
    compound_batch,
    direction_grid,
    get_task,
    make_batch,
)

__all__ = ["batch_from_demonstrations", "group_by_delay", "record_heldout", "record_student_data",
           "record_demonstrations", "student_rollouts", "student_rollouts_from_demonstrations",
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
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> ds = teacher_rollouts(Teacher(TeacherConfig(n_hidden=8)), ["HalfReach"], directions=[0.0, 1.0])
    >>> ds["hidden"].dims
    ('task', 'condition', 'repeat', 'time', 'unit')
    """
    import xarray as xr

    from cabra_analysis.rollouts import describe, validate_rollouts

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
    return validate_rollouts(describe(ds))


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
    >>> from cabra_models.networks.teacher import TeacherConfig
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
    """A :class:`~cabra_models.networks.student.StudentBatch` from one :class:`Demonstrations` (or several
    sharing a delay, concatenated), optionally the rows ``index``.

    Example
    -------
    >>> from cabra_models.networks.teacher import TeacherConfig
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


# ---------------------------------------------------------------------- student rollouts
SEGMENT = "segment"  # dimension of the per-segment codes (extension, retraction)
CUE = "cue"  # dimension of the decoder's task inputs (speed, go cue, visual target)
EPOCHS = ("stable", "delay", "movement", "hold")


def _epoch_labels(go_step: int, n_steps: int) -> np.ndarray:
    """Epoch of each sample (sample 0 the reset, in the stable epoch; sample t + 1 after step t)."""
    step = np.maximum(np.arange(n_steps + 1) - 1, 0)
    bounds = np.array([STABLE_STEPS, go_step, go_step + COMPOUND_STEPS])
    return np.array(EPOCHS, dtype=object)[np.searchsorted(bounds, step, side="right")].astype(str)


@torch.no_grad()
def student_rollouts_from_demonstrations(student: Student, demos: Mapping, *, repeats: int = 1,
                                         teacher_hash: str = "none", noise: bool = False, seed: int = 0):
    """The student's closed-loop rollouts on recorded demonstrations, as an xarray Dataset.

    ``demos`` maps (task, delay) to :class:`Demonstrations` of one delay, each with
    ``conditions x repeats`` trials (condition-major: trial ``c * repeats + r``), all tasks on the
    same directions. See :func:`student_rollouts` for the variables.

    Example
    -------
    >>> from cabra_models.networks.student import StudentConfig
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> demos = record_demonstrations(Teacher(TeacherConfig(n_hidden=8)), tasks=["FullReach"], delays=[25],
    ...                               directions=[0.0, 1.0])
    >>> ds = student_rollouts_from_demonstrations(Student(StudentConfig(n_hidden=8)), demos)
    >>> ds["core"].dims, ds["code_probs"].shape
    (('task', 'condition', 'repeat', 'time', 'unit'), (1, 2, 1, 2, 10))
    """
    import xarray as xr

    from cabra_analysis.rollouts import describe, validate_rollouts

    if not isinstance(student, Student):
        raise TypeError(f"student: expected a cabra_models.networks.student.Student, got {type(student).__name__}")
    if not isinstance(repeats, (int, np.integer)) or repeats < 1:
        raise ValueError(f"repeats: expected an int >= 1, got {repeats!r}")
    if not demos:
        raise ValueError("demos: no demonstrations given")
    items = [(task, check_demonstrations(d)) for (task, _), d in demos.items()]
    delays = {d.delay_steps for _, d in items}
    if len(delays) != 1:
        raise ValueError(f"demos: all demonstrations must share one delay (one time axis), got {sorted(delays)}")
    first = items[0][1]
    N = first.obs.shape[0]
    if N % repeats:
        raise ValueError(f"demos: {N} trials per task is not a multiple of repeats={repeats}")
    for task, d in items:
        if d.task != task:
            raise ValueError(f"demos: key {task!r} holds demonstrations of {d.task!r}")
        if d.obs.shape[0] != N or not torch.equal(d.direction, first.direction):
            raise ValueError(f"demos: {task} has other trials than {first.task} "
                             f"({d.obs.shape[0]} vs {N}, or other directions); all tasks need the same")
    C, R = N // repeats, int(repeats)
    grid = first.direction.reshape(C, R).double().numpy()
    phis = grid[:, 0]
    if not np.all(grid == phis[:, None]):
        raise ValueError("demos: the repeats of a condition must share its direction (trials condition-major)")
    cfg = student.config
    H, K, M = cfg.n_hidden, cfg.n_codes, cfg.n_segments
    L = first.n_steps
    D = first.delay_steps
    was = student.training
    student.eval()
    out: dict[str, list] = {k: [] for k in ("hidden", "core", "delta", "hand", "teacher_hand", "target",
                                            "excitation", "teacher_excitation", "cues", "codes", "boundary",
                                            "sigma", "segment_codes", "code_probs", "boundary_step",
                                            "task_probs")}
    nan = float("nan")
    try:
        for task, d in items:
            batch = batch_from_demonstrations(d)
            enc = student.encode(batch.obs, batch.excitation, hard=True)
            dec = student.decode(batch.cues, enc.z, enc.sigma, record_core=True)
            zero = torch.zeros(N, 1, H)
            hidden = torch.cat([zero, dec.hidden.float()], 1)  # (N, L+1, H) h~, sample 0 the reset state 0
            core = torch.cat([zero, dec.core.float()], 1)  # (N, L+1, H) h
            if not cfg.use_adapters:
                delta = torch.zeros_like(hidden)
            elif cfg.residual_form == "perturb":
                delta = hidden - core  # h~_t = h_t + D_t
            else:  # accumulate: h~_t = h~_{t-1} + D_t
                delta = torch.cat([zero, hidden[:, 1:] - hidden[:, :-1]], 1)
            pad = lambda x: torch.cat([torch.full_like(x[:, :1], nan), x], 1)  # noqa: E731  step t -> sample t+1
            p_b = torch.softmax(enc.boundary_logits.masked_fill(
                torch.arange(L) == 0, float("-inf")), -1)  # (N, L), step 0 excluded
            target = compound_batch(task, None, delay_steps=D, directions=d.direction.double().numpy()).target
            probs = torch.softmax(phase_mask_logits(enc.code_logits, cfg.phase_split), -1)  # (N, M, K)
            parts = {"hidden": hidden, "core": core, "delta": delta, "hand": dec.hand, "teacher_hand": batch.hand,
                     "target": target, "excitation": pad(dec.excitation), "teacher_excitation": pad(batch.excitation),
                     "cues": pad(batch.cues), "codes": pad(student.mixing_weights(enc.z, enc.sigma)),
                     "boundary": pad(p_b[..., None])[..., 0], "sigma": pad(enc.sigma[..., None])[..., 0],
                     "segment_codes": enc.z.argmax(-1), "code_probs": probs,
                     "boundary_step": enc.boundary.argmax(-1), "task_probs": torch.softmax(enc.task_logits, -1)}
            for k, v in parts.items():
                v = v.detach()
                v = v.float() if v.is_floating_point() else v
                out[k].append(v.reshape(C, R, *v.shape[1:]).numpy())
    finally:
        student.train(was)
    lead = ("task", "condition", "repeat", "time")
    trial = lead[:3]
    stack = lambda k: np.stack(out[k])  # noqa: E731
    tasks = [t for t, _ in items]
    dt = float(student.arm.dt)
    ds = xr.Dataset(
        {"hidden": (lead + ("unit",), stack("hidden")),
         "core": (lead + ("unit",), stack("core")),
         "delta": (lead + ("unit",), stack("delta")),
         "hand": (lead + ("xy",), stack("hand")),
         "teacher_hand": (lead + ("xy",), stack("teacher_hand")),
         "target": (lead + ("xy",), stack("target")),
         "excitation": (lead + ("muscle",), stack("excitation")),
         "teacher_excitation": (lead + ("muscle",), stack("teacher_excitation")),
         "cues": (lead + (CUE,), stack("cues")),
         "codes": (lead + ("code",), stack("codes")),
         "boundary": (lead, stack("boundary")),
         "sigma": (lead, stack("sigma")),
         "segment_codes": (trial + (SEGMENT,), stack("segment_codes").astype(np.int64)),
         "code_probs": (trial + (SEGMENT, "code"), stack("code_probs")),
         "boundary_step": (trial, stack("boundary_step").astype(np.int64)),
         "task_probs": (trial + ("task_class",), stack("task_probs"))},
        coords={"task": tasks, "condition": np.arange(C), "direction": ("condition", phis),
                "repeat": np.arange(R), "time": np.arange(L + 1) * dt,
                "epoch": ("time", _epoch_labels(first.go_step, L)),
                "unit": np.arange(H), "muscle": list(MUSCLE_NAMES), "xy": ["x", "y"],
                CUE: list(TASK_INPUT_NAMES[CUE_SLICE]), "code": np.arange(K), SEGMENT: np.arange(M),
                "task_class": list(FULL_TASKS[:cfg.n_tasks])},
        attrs={"model": "student", "checkpoint_hash": weights_hash(student), "teacher_checkpoint_hash": teacher_hash,
               "seed": int(seed), "cabra_version": __version__, "dt": dt, "delay_steps": int(D),
               "go_step": int(first.go_step), "midpoint": int(first.midpoint), "noise": int(noise),
               "repeats": R, "residual_form": cfg.residual_form,
               "conditions": f"{len(tasks)} tasks x {C} directions x {R} repeats, delay {D}, "
                             f"{COMPOUND_STEPS}-step movement, teacher noise {'on' if noise else 'off'}",
               "encoder": "natural codes and boundary: argmax (student.encode(hard=True))",
               "time_convention": "sample 0 is the reset; sample t+1 follows step t, whose inputs, excitation, "
                                  "codes and boundary probability are stored at t+1 (NaN at sample 0); hidden, "
                                  "core and delta are 0 at sample 0 (the LSTM's initial state)",
               "delta": "h~_t - h_t (perturb) or h~_t - h~_{t-1} (accumulate): the active adapter perturbation",
               "codes": "per step: each code's weight (1 - sigma_t) z_0 + sigma_t z_1 (one-hot under argmax codes)"},
    )
    return validate_rollouts(describe(ds))


@torch.no_grad()
def student_rollouts(student: Student, teacher: Teacher, tasks: Sequence[str] = FULL_TASKS, *,
                     directions: Sequence[float] | None = None, repeats: int = 1, delay_steps: int = 50,
                     noise: bool = False, seed: int = 0):
    """The student's closed-loop rollouts on the teacher's demonstrations, as an xarray Dataset.

    The teacher records the demonstrations (:func:`record_demonstrations`; ``noise=True`` turns its
    training noise on, and the repeats of a direction then differ by noise), the student's encoder
    reads them (natural codes and boundary: ``student.encode(..., hard=True)``) and its decoder runs
    in closed loop under them (``student.decode(..., record_core=True)``).

    Parameters
    ----------
    tasks : sequence of str
        Compound tasks (of ``FULL_TASKS``); a 200-step movement each.
    directions : sequence of float, optional
        Reach directions (rad); default the 32 test directions.
    repeats : int
        Trials per task and direction.
    delay_steps : int
        The one delay of every trial (so all share the time axis, ``L + 1 = 251 + delay_steps`` samples).
    noise : bool
        The teacher's training noise in the demonstrations.
    seed : int
        Seeds that noise: same seed, same dataset.

    Returns
    -------
    xarray.Dataset
        In :mod:`cabra_analysis.rollouts`' schema, time as in :func:`teacher_rollouts` (sample 0 the
        reset, sample t + 1 after step t; coordinate ``epoch`` on ``time`` names each sample's epoch,
        attrs ``go_step`` and ``midpoint``). Over (task, condition, repeat, time, ...): ``hidden``
        (the perturbed state h~_t the readout reads), ``core`` (h_t), ``delta`` (the active adapter
        perturbation), ``hand``, ``teacher_hand``, ``target``, ``excitation``, ``teacher_excitation``,
        ``cues`` (the decoder's task inputs), ``codes`` (each code's weight at each step),
        ``boundary`` (p(b), the encoder's boundary distribution over steps) and ``sigma`` (the
        segment-1 mask). Per trial: ``segment_codes`` (segment: the argmax code of each segment),
        ``code_probs`` (segment, code: p(z), phase mask applied), ``boundary_step`` (argmax of p(b)) and
        ``task_probs`` (p(task)). Attrs: both networks' ``weights_hash`` (``checkpoint_hash``,
        ``teacher_checkpoint_hash``), ``seed``, ``conditions``, ``noise``.

    Example
    -------
    >>> from cabra_models.persistence.zoo import load_student, load_teacher
    >>> ds = student_rollouts(load_student(), load_teacher(), ["FullReach"], directions=[0.0])
    >>> ds["segment_codes"].values.tolist()
    [[[[2, 6]]]]
    >>> bool(abs(ds["hand"] - ds["teacher_hand"]).sum("xy").mean() < 0.01)
    True
    """
    if not isinstance(teacher, Teacher):
        raise TypeError(f"teacher: expected a cabra_models.networks.teacher.Teacher, got {type(teacher).__name__}")
    tasks = list(tasks)
    if not tasks:
        raise ValueError("tasks: expected at least one of FULL_TASKS")
    bad = [t for t in tasks if t not in FULL_TASKS]
    if bad:
        raise ValueError(f"tasks: the student's tasks are {FULL_TASKS}, got {bad}")
    phis = np.asarray(direction_grid("test") if directions is None else directions, dtype=np.float64)
    if phis.ndim != 1 or phis.size == 0 or not np.all(np.isfinite(phis)):
        raise ValueError(f"directions: expected a non-empty 1-D sequence of finite angles (rad), got shape {phis.shape}")
    if not isinstance(repeats, (int, np.integer)) or repeats < 1:
        raise ValueError(f"repeats: expected an int >= 1, got {repeats!r}")
    if not isinstance(delay_steps, (int, np.integer)) or delay_steps < 1:
        raise ValueError(f"delay_steps: expected an int >= 1, got {delay_steps!r}")
    demos = record_demonstrations(teacher, tasks=tasks, delays=[int(delay_steps)], directions=np.repeat(phis, repeats),
                                  noise=noise, seed=seed)
    return student_rollouts_from_demonstrations(student, demos, repeats=repeats, teacher_hash=weights_hash(teacher),
                                                noise=noise, seed=seed)


# ---------------------------------------------------------------------- data
def record_student_data(teacher, *, repeats: int = 1, noise: bool = False, seed: int = 0,
                        delays=DELAYS, tasks=FULL_TASKS) -> dict[str, dict]:
    """Training (16 training directions) and held-out (32 test directions, noise-free) demonstrations.

    Example
    -------
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> data = record_student_data(Teacher(TeacherConfig(n_hidden=8)), tasks=["FullReach"], delays=[25])
    >>> data["train"]["FullReach", 25].obs.shape[0], data["heldout"]["FullReach", 25].obs.shape[0]
    (16, 32)
    """
    train = record_demonstrations(teacher, tasks=tasks, delays=delays, repeats=repeats, noise=noise, seed=seed)
    return {"train": train, "heldout": record_heldout(teacher, seed=seed, delays=delays, tasks=tasks)}


def record_heldout(teacher, *, seed: int = 0, delays=DELAYS, tasks=FULL_TASKS) -> dict:
    """The students' held-out demonstrations (32 test directions, every delay, noise off, seed
    ``seed + 1``), as :func:`record_student_data` records them."""
    return record_demonstrations(teacher, tasks=tasks, delays=delays, directions=direction_grid("test"),
                                 noise=False, seed=seed + 1)

