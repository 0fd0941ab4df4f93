r"""Figure 2 (``fig:architecture``): the teacher-student framework, drawn from real data.

The paper's Figure 2 is a schematic; here every panel shows what the shipped networks do on one
real trial.

Panels
------
A (left)
    The teacher's task inputs over one real trial (speed, go cue, visual target x and y; the rule
    one-hot is constant and named in the title), epochs shaded.
A (right)
    The arm at postures along that trial, drawn from the arm's own geometry (link lengths of
    :class:`cabra_models.plant.arm.ArmParams`; joint angles from the hand by the arm's inverse kinematics,
    elbow in its joint range), and the hand path.
B (three panels)
    The encoder on one real demonstration of each task: p(task) (rows: the task demonstrated),
    p(z) per segment over the ten codes (rows: task x segment), and p(b), the boundary
    distribution over time, with the movement's midpoint dashed.
C (two panels)
    The decoder in closed loop under those codes: the student's hand path of one task coloured by
    the active adapter (the teacher's in gray), and for every task the active code over time.

Choices where the paper is silent
---------------------------------
- One direction for every task (0 rad: the movement goes out to the right), delay 50, no noise;
  panel A shows Figure-8 (the task with the most structure) and the arm at 7 evenly spaced steps
  of the movement.
- p(z) is the softmax of the encoder's code logits after the phase mask (codes z0-z4 can only
  extend, z5-z9 only retract); the codes used are their argmax, the boundary p(b)'s argmax.

Examples
--------
>>> data = prepare(use_cache=False, config=SMALL)
>>> fig = draw(data)
>>> len(fig.axes)
7
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from figures import style
from figures.numbers import Number
from figures.paths import CACHE_DIR, cached_dataset, shipped_manifests

__all__ = [
    "SMALL",
    "Fig2Config",
    "compute",
    "draw",
    "numbers",
    "panel_active_codes",
    "panel_arm",
    "panel_boundary",
    "panel_code_probs",
    "panel_decoder_path",
    "panel_task_probs",
    "panel_teacher_inputs",
    "prepare",
]

log = logging.getLogger(__name__)
NAME = "fig2"
CACHE_VERSION = 1  # bump when compute() changes what it returns for the same inputs
SHORT = {"FullReach": "Reach", "FullCircleClk": "CW", "FullCircleCClk": "CCW", "Figure8": "F8", "Figure8Inv": "F8Inv"}
INPUT_COMMAND = "shipped with the repository (python -m cabra_models ship-student runs/student/best.pt --dest data/student)"


@dataclass(frozen=True)
class Fig2Config:
    """The trials Figure 2 shows."""

    tasks: tuple[str, ...] = ("FullReach", "FullCircleClk", "FullCircleCClk", "Figure8", "Figure8Inv")
    direction: float = 0.0
    delay_steps: int = 50
    shown_task: str = "Figure8"
    n_postures: int = 7


#: fewer tasks, for examples and tests
SMALL = Fig2Config(tasks=("FullReach", "Figure8"))


def compute(student, teacher, config: Fig2Config = Fig2Config()) -> xr.Dataset:
    """The teacher's trial, the arm's postures and the encoder's and decoder's outputs.

    Examples
    --------
    >>> from cabra_models.networks.student import Student, StudentConfig
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> ds = compute(Student(StudentConfig(n_hidden=8)), Teacher(TeacherConfig(n_hidden=8)), SMALL)
    >>> ds["code_probs"].dims
    ('task', 'segment', 'code')
    """
    import torch

    from cabra_models.experiments.rollout import student_rollouts
    from cabra_models.plant.arm import ArmParams, fingertip, inverse_kinematics
    from cabra_models.plant.tasks import CUE_SLICE, TASK_INPUT_NAMES, compound_batch

    if config.shown_task not in config.tasks:
        raise ValueError(f"shown_task {config.shown_task!r} is not one of the tasks {config.tasks}")
    with torch.no_grad():
        batch = compound_batch(config.shown_task, None, delay_steps=config.delay_steps,
                               directions=[config.direction])
        out = teacher.rollout(batch, noise=False)
        roll = student_rollouts(student, teacher, config.tasks, directions=[config.direction],
                                delay_steps=config.delay_steps)
    hand = out.hand[0].double().numpy()  # (L+1, 2)
    q = inverse_kinematics(hand)
    ik_err = float(np.abs(fingertip(q) - hand).max())
    go, T = batch.go_step, batch.movement_steps
    steps = np.linspace(go, go + T, config.n_postures).round().astype(int)
    p = ArmParams()
    elbow = np.stack([p.l1 * np.cos(q[steps, 0]), p.l1 * np.sin(q[steps, 0])], -1)
    one = roll.isel(condition=0, repeat=0)
    codes = one["codes"].fillna(0).values  # (task, time, code)
    active = np.where(np.isnan(one["codes"].values).all(-1), -1, codes.argmax(-1))
    cue_names = list(TASK_INPUT_NAMES[CUE_SLICE])
    ds = xr.Dataset(
        {"teacher_cues": (("time", "cue"), np.concatenate(
            [np.full((1, len(cue_names)), np.nan), out.inputs[0, :, CUE_SLICE].numpy()])),
         "teacher_arm_hand": (("time", "xy"), hand),
         "posture_elbow": (("posture", "xy"), elbow), "posture_hand": (("posture", "xy"), hand[steps]),
         "task_probs": (("task", "task_class"), one["task_probs"].values),
         "code_probs": (("task", "segment", "code"), one["code_probs"].values),
         "boundary": (("task", "time"), one["boundary"].values),
         "boundary_step": ("task", one["boundary_step"].values),
         "segment_codes": (("task", "segment"), one["segment_codes"].values),
         "active_code": (("task", "time"), active),
         "hand": (("task", "time", "xy"), one["hand"].values),
         "teacher_hand": (("task", "time", "xy"), one["teacher_hand"].values)},
        coords={"time": one["time"].values, "epoch": ("time", one["epoch"].values), "cue": cue_names,
                "xy": ["x", "y"], "posture": steps, "task": list(config.tasks),
                "task_class": one["task_class"].values, "segment": [0, 1], "code": one["code"].values},
        attrs={"config": json.dumps(asdict(config)), "shown_task": config.shown_task, "rule": int(batch.rule[0]),
               "go_step": int(go), "midpoint": int(roll.attrs["midpoint"]), "ik_max_error": ik_err,
               "student_hash": roll.attrs["checkpoint_hash"], "teacher_hash": roll.attrs["teacher_checkpoint_hash"],
               "conditions": roll.attrs["conditions"]},
    )
    return ds


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False, config: Fig2Config = Fig2Config(),
            use_cache: bool = True) -> xr.Dataset:
    """Figure 2's data from the shipped student and teacher, cached (keyed by ``config`` and the
    shipped files' checksums).

    Examples
    --------
    >>> import tempfile
    >>> d = prepare(Path(tempfile.mkdtemp()), config=SMALL)
    >>> d["segment_codes"].values.tolist()
    [[2, 6], [3, 9]]
    """
    from cabra_models.persistence.zoo import STUDENT_DIR, TEACHER_DIR, load_student, load_teacher

    key = {**asdict(config), "version": CACHE_VERSION, "inputs": shipped_manifests(INPUT_COMMAND)}
    return cached_dataset(NAME, key, lambda: compute(load_student(STUDENT_DIR), load_teacher(TEACHER_DIR), config), cache_dir,
                          refresh=refresh, use_cache=use_cache)


# ---------------------------------------------------------------- panels

def _shade_epochs(ax: Axes, data: xr.Dataset) -> None:
    t = data["time"].values
    for name, shade in (("delay", "0.93"), ("hold", "0.93")):
        sel = t[data["epoch"].values == name]
        if sel.size:
            ax.axvspan(sel[0], sel[-1], color=shade, lw=0, zorder=0)


def panel_teacher_inputs(ax: Axes, data: xr.Dataset) -> None:
    """A, left: the teacher's task inputs over the trial, epochs shaded.

    Examples
    --------
    >>> fig = Figure(); panel_teacher_inputs(fig.add_subplot(), prepare(config=SMALL))
    """
    _shade_epochs(ax, data)
    t = data["time"].values
    colors = style.motif_colors(4)
    for col, cue in zip(colors, data["cue"].values):
        ax.plot(t, data["teacher_cues"].sel(cue=cue), color=col, lw=0.9, label=str(cue).replace("_", " "))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("teacher input")
    ax.set_title(f"{data.attrs['shown_task']} (rule {data.attrs['rule']}), one trial")
    ax.legend(loc="center left", fontsize=5, handlelength=1.2)


def panel_arm(ax: Axes, data: xr.Dataset) -> None:
    """A, right: the arm (shoulder at the origin) at postures along the movement, and the hand path.

    Examples
    --------
    >>> fig = Figure(); panel_arm(fig.add_subplot(), prepare(config=SMALL))
    """
    hand = data["teacher_arm_hand"].values
    ax.plot(hand[:, 0], hand[:, 1], color="k", lw=0.8)
    n = data.sizes["posture"]
    cmap = style.motif_colors(n)
    for i in range(n):
        e, h = data["posture_elbow"].values[i], data["posture_hand"].values[i]
        ax.plot([0, e[0], h[0]], [0, e[1], h[1]], color=cmap[i], lw=1.4, solid_capstyle="round", alpha=0.85)
        ax.plot([e[0]], [e[1]], "o", color=cmap[i], ms=2)
    ax.plot([0], [0], "s", color="0.3", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"arm at {n} steps of the movement")


def panel_task_probs(ax: Axes, data: xr.Dataset) -> None:
    """B: the encoder's p(task) for one demonstration of each task.

    Examples
    --------
    >>> fig = Figure(); panel_task_probs(fig.add_subplot(), prepare(config=SMALL))
    """
    ax.imshow(data["task_probs"].values, vmin=0, vmax=1, cmap="Greys", aspect="auto")
    ax.set_yticks(range(data.sizes["task"]), [SHORT.get(str(t), str(t)) for t in data["task"].values])
    ax.set_xticks(range(data.sizes["task_class"]), [SHORT.get(str(t), str(t)) for t in data["task_class"].values],
                  rotation=90, fontsize=5)
    ax.set_title("p(task)")
    ax.tick_params(length=0)


def panel_code_probs(ax: Axes, data: xr.Dataset) -> None:
    """B: the encoder's p(z) per segment (rows: task x segment) over the ten codes.

    Examples
    --------
    >>> fig = Figure(); panel_code_probs(fig.add_subplot(), prepare(config=SMALL))
    """
    p = data["code_probs"].values  # (task, segment, code)
    ax.imshow(p.reshape(-1, p.shape[-1]), vmin=0, vmax=1, cmap="Greys", aspect="auto")
    labels = [f"{SHORT.get(str(t), str(t))} {'ext' if s == 0 else 'ret'}" for t in data["task"].values for s in (0, 1)]
    ax.set_yticks(range(len(labels)), labels, fontsize=5)
    ax.set_xticks(range(p.shape[-1]), [f"z{k}" for k in data["code"].values], fontsize=5)
    ax.set_title("p(z) per segment")
    ax.tick_params(length=0)


def panel_boundary(ax: Axes, data: xr.Dataset) -> None:
    """B: the boundary distribution p(b) over time for each task, the midpoint dashed.

    Examples
    --------
    >>> fig = Figure(); panel_boundary(fig.add_subplot(), prepare(config=SMALL))
    """
    t = data["time"].values
    colors = style.motif_colors(data.sizes["task"])
    for col, task in zip(colors, data["task"].values):
        ax.plot(t, data["boundary"].sel(task=task), color=col, lw=0.9, label=SHORT.get(str(task), str(task)))
    ax.axvline(t[data.attrs["midpoint"] + 1], color="0.4", ls="--", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("p(b)")
    ax.set_title("boundary")
    ax.legend(fontsize=5, loc="upper left", handlelength=1.0)


def panel_decoder_path(ax: Axes, data: xr.Dataset) -> None:
    """C: the student's hand path of the shown task, coloured by the active adapter (teacher gray).

    Examples
    --------
    >>> fig = Figure(); panel_decoder_path(fig.add_subplot(), prepare(config=SMALL))
    """
    task = data.attrs["shown_task"]
    d = data.sel(task=task)
    colors = style.motif_colors(data.sizes["code"])
    th = d["teacher_hand"].values
    ax.plot(th[:, 0], th[:, 1], color="0.7", lw=2.5, label="teacher")
    hand, act = d["hand"].values, d["active_code"].values
    segs = np.stack([hand[:-1], hand[1:]], 1)  # (L, 2, 2): sample t -> t+1 is step t, its code at t+1
    codes = act[1:]
    lc = LineCollection(segs, colors=[colors[c] for c in codes], lw=1.0)
    ax.add_collection(lc)
    for c in sorted(set(codes.tolist())):
        ax.plot([], [], color=colors[c], label=f"student, z{c}")
    ax.plot(hand[0, 0], hand[0, 1], "o", color="tab:green", ms=3)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"decoder, {SHORT.get(task, task)}")
    ax.legend(fontsize=5, loc="best", handlelength=1.2)


def panel_active_codes(ax: Axes, data: xr.Dataset) -> None:
    """C: the active code over time for each task (colour = code, label at each segment).

    Examples
    --------
    >>> fig = Figure(); panel_active_codes(fig.add_subplot(), prepare(config=SMALL))
    """
    from matplotlib.colors import ListedColormap

    K = data.sizes["code"]
    act = data["active_code"].values.astype(float)
    act[act < 0] = np.nan
    t = data["time"].values
    ax.imshow(act, aspect="auto", cmap=ListedColormap(style.motif_colors(K)), vmin=-0.5, vmax=K - 0.5,
              interpolation="nearest", extent=(t[0], t[-1], data.sizes["task"] - 0.5, -0.5))
    for i, task in enumerate(data["task"].values):
        b = int(data["boundary_step"].sel(task=task)) + 1
        for s, (lo, hi) in enumerate(((t[1], t[b]), (t[b], t[-1]))):
            ax.text((lo + hi) / 2, i, f"z{int(data['segment_codes'].sel(task=task).values[s])}", ha="center",
                    va="center", fontsize=5, color="white")
    ax.set_yticks(range(data.sizes["task"]), [SHORT.get(str(t), str(t)) for t in data["task"].values])
    ax.set_xlabel("time (s)")
    ax.set_title("active adapter")


def draw(data: xr.Dataset) -> Figure:
    """Figure 2: the teacher (A), the encoder (B), the decoder (C).

    Examples
    --------
    >>> draw(prepare(config=SMALL)).get_size_inches().round(1).tolist()
    [7.2, 6.4]
    """
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 6.4))
        outer = fig.add_gridspec(3, 1, height_ratios=[1.0, 1.0, 1.0], hspace=0.6, left=0.08, right=0.98,
                                 bottom=0.07, top=0.96)
        row_a = outer[0].subgridspec(1, 2, width_ratios=[1.6, 1.0], wspace=0.3)
        row_b = outer[1].subgridspec(1, 3, width_ratios=[0.8, 1.1, 1.3], wspace=0.5)
        row_c = outer[2].subgridspec(1, 2, width_ratios=[1.0, 1.8], wspace=0.3)
        ax_in, ax_arm = fig.add_subplot(row_a[0]), fig.add_subplot(row_a[1])
        ax_task, ax_code, ax_b = (fig.add_subplot(g) for g in row_b)
        ax_path, ax_act = fig.add_subplot(row_c[0]), fig.add_subplot(row_c[1])
        panel_teacher_inputs(ax_in, data)
        panel_arm(ax_arm, data)
        panel_task_probs(ax_task, data)
        panel_code_probs(ax_code, data)
        panel_boundary(ax_b, data)
        panel_decoder_path(ax_path, data)
        panel_active_codes(ax_act, data)
        style.panel_label(ax_in, "A", x=-0.12, y=1.08)
        style.panel_label(ax_task, "B", x=-0.6, y=1.08)
        style.panel_label(ax_path, "C", x=-0.35, y=1.08)
    return fig


def numbers(data: xr.Dataset) -> list[Number]:
    """The paper quotes no number for Figure 2; ours describe the trials it shows.

    Examples
    --------
    >>> [n.id for n in numbers(prepare(config=SMALL))][:1]
    ['fig2_task_prob_min']
    """
    tp = data["task_probs"]
    own = [float(tp.sel(task=t, task_class=t)) for t in data["task"].values]
    shift = data["boundary_step"].values - data.attrs["midpoint"]
    err = np.abs(data["hand"] - data["teacher_hand"]).sum("xy").mean("time")
    return [
        Number("fig2_task_prob_min", NAME, "encoder's p(true task), lowest over the shown demonstrations",
               float(min(own)), "probability", note=data.attrs["conditions"]),
        Number("fig2_code_prob_min", NAME, "encoder's p(chosen code), lowest over tasks and segments",
               float(data["code_probs"].max("code").min()), "probability"),
        Number("fig2_boundary_shift_max", NAME, "largest |argmax boundary - movement midpoint| over the shown trials",
               float(np.abs(shift).max()), "steps"),
        Number("fig2_hand_l1_max", NAME, "student hand L1 to the teacher, worst shown trial", float(err.max()), "m"),
    ]
