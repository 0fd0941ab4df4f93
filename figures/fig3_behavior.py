r"""Figure 3 (``fig:behavior``): the student executes the compound movements, and its codes matter.

Panels
------
Top row
    One 5 x 5 heatmap per task: the student's hand L1 to the teacher (m, mean over the steps of
    the whole trial and over the directions) under every forced (extension, retraction) code
    pair; rows are the extension codes z0-z4, columns the retraction codes z5-z9. One shared
    logarithmic colour scale over the five; a star marks the natural pair (the modal argmax pair
    the encoder picks for the task).
Bottom row
    Hand paths under the natural codes for a few directions: the expert (the teacher's recorded
    demonstration) in black, the student dashed blue, a green dot at the start.

Choices where the paper is silent
---------------------------------
- Conditions: the five full tasks with a 200-step movement, delay 50, the 32 test directions, no
  noise (``FIGURES.md``'s evaluation conditions); every cell of a heatmap is 32 closed-loop
  rollouts, scored against the teacher's recorded hand.
- Natural pair: the modal argmax (extension, retraction) pair over the 32 directions; the numbers
  report gives how many directions agree. Forced runs keep each trial's own argmax boundary
  (:func:`cabra_models.experiments.evaluate.forced_codes`).
- Expert = the teacher's closed-loop rollout (its recorded demonstration), not the target path.
- Colour map ``viridis``, log scale from the smallest to the largest cell over all five tasks.
- Bottom row: 4 of the 32 directions (0, 90, 180, 270 degrees), whole trial.
- Retraction codes: the paper's student shares two; ours uses five. The numbers report gives, from
  the forced-code table and the encoder's code probabilities, what sharing would cost: in hand L1
  (the best assignment of every task to one of two retraction codes, with its natural extension
  code) against the batch KL_z term the recipe trains with (``kl_z_over="batch"``), which is
  smallest when the batch uses all five retraction codes equally.

Examples
--------
>>> data = prepare(use_cache=False, config=SMALL)
>>> fig = draw(data)
>>> len(fig.axes) == 2 * data.sizes["task"] + 1  # two panels per task and a colour bar
True
"""

from __future__ import annotations

import itertools
import json
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from figures import style
from figures.numbers import Number
from figures.paths import CACHE_DIR, cached_dataset, shipped_manifests

__all__ = [
    "SMALL",
    "Fig3Config",
    "color_norm",
    "compute",
    "draw",
    "numbers",
    "panel_forced_codes",
    "panel_hand_paths",
    "prepare",
]

log = logging.getLogger(__name__)
NAME = "fig3"
CACHE_VERSION = 1  # bump when compute() changes what it returns for the same inputs
SHORT = {"FullReach": "Reach", "FullCircleClk": "Circle CW", "FullCircleCClk": "Circle CCW", "Figure8": "Figure-8",
         "Figure8Inv": "Figure-8 Inv."}
INPUT_COMMAND = "shipped with the repository (python -m cabra_models ship-student runs/student/best.pt --dest data/student)"


@dataclass(frozen=True)
class Fig3Config:
    """Conditions of Figure 3 (``directions=None``: the 32 test directions)."""

    tasks: tuple[str, ...] = ("FullReach", "FullCircleClk", "FullCircleCClk", "Figure8", "Figure8Inv")
    directions: tuple[float, ...] | None = None
    delay_steps: int = 50
    shown_directions: tuple[float, ...] = (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)


#: a few trials, for examples and tests (seconds)
SMALL = Fig3Config(tasks=("FullReach", "Figure8"), directions=(0.0, math.pi / 2), shown_directions=(0.0,))


def compute(student, teacher, config: Fig3Config = Fig3Config()) -> xr.Dataset:
    """Forced-code tables, natural pairs, hand L1 and hand paths (see the module docstring).

    Examples
    --------
    >>> from cabra_models.networks.student import Student, StudentConfig
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> ds = compute(Student(StudentConfig(n_hidden=8)), Teacher(TeacherConfig(n_hidden=8)), SMALL)
    >>> ds["forced"].dims, ds["forced"].shape
    (('task', 'ext', 'ret'), (2, 5, 5))
    """
    import torch

    from cabra_models.experiments.evaluate import forced_codes
    from cabra_models.experiments.rollout import record_demonstrations, student_rollouts_from_demonstrations
    from cabra_models.networks.segmentation import kl_usage_uniform
    from cabra_models.persistence.checkpoint import weights_hash
    from cabra_models.plant.tasks import direction_grid

    phis = np.asarray(direction_grid("test") if config.directions is None else config.directions, dtype=np.float64)
    shown = [int(np.argmin(np.abs(np.angle(np.exp(1j * (phis - s)))))) for s in config.shown_directions]
    with torch.no_grad():
        demos = record_demonstrations(teacher, tasks=config.tasks, delays=[config.delay_steps], directions=phis)
        roll = student_rollouts_from_demonstrations(student, demos, teacher_hash=weights_hash(teacher))
        table = forced_codes(student, demos)
    tasks = list(config.tasks)
    P = table.sizes["ext"]
    pairs = roll["segment_codes"].isel(repeat=0).values  # (task, condition, 2)
    nat_ext, nat_ret, agree = [], [], []
    for k in range(len(tasks)):
        counts: dict[tuple[int, int], int] = {}
        for e, r in pairs[k]:
            counts[int(e), int(r)] = counts.get((int(e), int(r)), 0) + 1
        (e, r), n = max(counts.items(), key=lambda kv: (kv[1], -kv[0][0], -kv[0][1]))
        nat_ext.append(e)
        nat_ret.append(r)
        agree.append(n / len(pairs[k]))
    err = np.abs(roll["hand"] - roll["teacher_hand"]).sum("xy")  # (task, condition, repeat, time)
    moving = roll["epoch"].isin(["movement", "hold"])
    # retraction usage over the batch (every task equally often, as in training)
    probs = roll["code_probs"].sel(segment=1).values.reshape(-1, roll.sizes["code"])[:, P:]  # (N, P)
    usage = probs.mean(0)
    # the cheapest sharing of two retraction codes, in hand L1 (natural extension code each)
    ft = table.sel(task=tasks).values  # (task, ext, ret)
    rows = ft[np.arange(len(tasks)), [e for e in nat_ext]]  # (task, ret)
    best_pair, best_cost, best_split = None, np.inf, None
    for a, b in itertools.combinations(range(P), 2):
        pick = np.where(rows[:, a] <= rows[:, b], a, b)
        if len(set(pick.tolist())) < 2:
            continue
        cost = float(rows[np.arange(len(tasks)), pick].mean())
        if cost < best_cost:
            best_pair, best_cost, best_split = (a, b), cost, np.bincount(pick, minlength=P)
    natural_cell = ft[np.arange(len(tasks)), nat_ext, [r - P for r in nat_ret]]
    beta_z = float(student.config.beta_z)
    share_usage = (best_split / best_split.sum()) if best_split is not None else np.full(P, np.nan)
    off_row = np.array([np.delete(ft[k], nat_ext[k], axis=0).mean() for k in range(len(tasks))])
    in_row_other = np.array([np.delete(rows[k], nat_ret[k] - P).mean() for k in range(len(tasks))])
    lead = ("task", "shown", "time", "xy")
    ds = xr.Dataset(
        {"forced": (("task", "ext", "ret"), ft),
         "natural_ext": ("task", np.array(nat_ext)), "natural_ret": ("task", np.array(nat_ret)),
         "agreement": ("task", np.array(agree)),
         "hand_l1": ("task", err.mean(("condition", "repeat", "time")).values),
         "hand_l1_movement_hold": ("task", err.where(moving).mean(("condition", "repeat", "time")).values),
         "natural_cell": ("task", natural_cell),
         "ret_swap_mean": ("task", in_row_other), "ext_swap_mean": ("task", off_row),
         "student_hand": (lead, roll["hand"].isel(repeat=0, condition=shown).values),
         "teacher_hand": (lead, roll["teacher_hand"].isel(repeat=0, condition=shown).values),
         "ret_usage": ("ret", usage), "share_usage": ("ret", share_usage)},
        coords={"task": tasks, "ext": table["ext"].values, "ret": table["ret"].values,
                "shown": [float(phis[i]) for i in shown], "time": roll["time"].values, "xy": ["x", "y"]},
        attrs={"config": json.dumps(asdict(config)), "student_hash": roll.attrs["checkpoint_hash"],
               "teacher_hash": roll.attrs["teacher_checkpoint_hash"], "conditions": roll.attrs["conditions"],
               "beta_z": beta_z, "kl_z_over": student.config.kl_z_over,
               "ret_kl_natural": kl_usage_uniform(usage), "ret_kl_shared": kl_usage_uniform(share_usage)
               if best_split is not None else float("nan"),
               "share_pair": json.dumps([int(c + P) for c in best_pair]) if best_pair else "[]",
               "share_hand_l1": best_cost, "natural_hand_l1": float(natural_cell.mean())},
    )
    return ds


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False, config: Fig3Config = Fig3Config(),
            use_cache: bool = True, student_folder: Path | None = None) -> xr.Dataset:
    """Figure 3's data from the shipped student (or the shipped student in ``student_folder``, e.g. an
    extra training seed's) and teacher, cached (keyed by ``config`` and the shipped files' checksums).

    Examples
    --------
    >>> import tempfile
    >>> d = prepare(Path(tempfile.mkdtemp()), config=SMALL)
    >>> d["natural_ext"].values.tolist()
    [2, 3]
    """
    from cabra_models.persistence.zoo import STUDENT_DIR, TEACHER_DIR, load_student, load_teacher

    folder = Path(student_folder or STUDENT_DIR)
    key = {**asdict(config), "version": CACHE_VERSION, "inputs": shipped_manifests(INPUT_COMMAND, (folder, "teacher"))}
    return cached_dataset(NAME, key, lambda: compute(load_student(folder), load_teacher(TEACHER_DIR), config), cache_dir,
                          refresh=refresh, use_cache=use_cache)


# ---------------------------------------------------------------- panels

def color_norm(data: xr.Dataset) -> LogNorm:
    """The one log colour scale of the five heatmaps: smallest to largest cell over all tasks.

    Examples
    --------
    >>> d = prepare(config=SMALL)
    >>> color_norm(d).vmax == float(d["forced"].max())
    True
    """
    return LogNorm(vmin=float(data["forced"].min()), vmax=float(data["forced"].max()))


def panel_forced_codes(ax: Axes, data: xr.Dataset, task: str, norm: LogNorm):
    """Top row: one task's forced-code hand L1 (ext rows x ret columns), natural pair starred.

    Examples
    --------
    >>> d = prepare(config=SMALL)
    >>> fig = Figure(); im = panel_forced_codes(fig.add_subplot(), d, "FullReach", color_norm(d))
    """
    t = data.sel(task=task)
    im = ax.imshow(t["forced"].values, norm=norm, cmap="viridis", origin="upper")
    ext, ret = data["ext"].values, data["ret"].values
    ax.scatter([int(np.flatnonzero(ret == int(t["natural_ret"]))[0])],
               [int(np.flatnonzero(ext == int(t["natural_ext"]))[0])],
               marker="*", s=60, color="white", ec="k", lw=0.4, zorder=3)
    ax.set_xticks(range(len(ret)), [f"z{r}" for r in ret], fontsize=5)
    ax.set_yticks(range(len(ext)), [f"z{e}" for e in ext], fontsize=5)
    ax.set_title(SHORT.get(task, task))
    ax.tick_params(length=0)
    for s in ax.spines.values():
        s.set_visible(False)
    return im


def panel_hand_paths(ax: Axes, data: xr.Dataset, task: str) -> None:
    """Bottom row: expert (black) and student (dashed blue) hand paths under the natural codes.

    Examples
    --------
    >>> fig = Figure(); panel_hand_paths(fig.add_subplot(), prepare(config=SMALL), "Figure8")
    """
    t = data.sel(task=task)
    for i in range(t.sizes["shown"]):
        ex, st = t["teacher_hand"].isel(shown=i).values, t["student_hand"].isel(shown=i).values
        ax.plot(ex[:, 0], ex[:, 1], color="k", lw=1.0, label="expert" if i == 0 else None)
        ax.plot(st[:, 0], st[:, 1], color="tab:blue", ls="--", lw=1.0, label="student" if i == 0 else None)
        ax.plot(ex[0, 0], ex[0, 1], "o", color="tab:green", ms=3, zorder=3)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.text(0.02, 0.02, f"L1 {float(t['hand_l1']):.4f} m", transform=ax.transAxes, fontsize=5, va="bottom")


def draw(data: xr.Dataset) -> Figure:
    """Figure 3: forced-code heatmaps (top), hand paths (bottom).

    Examples
    --------
    >>> draw(prepare(config=SMALL)).get_size_inches().round(1).tolist()
    [7.2, 3.4]
    """
    tasks = [str(t) for t in data["task"].values]
    n = len(tasks)
    norm = color_norm(data)
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 3.4))
        gs = fig.add_gridspec(2, n + 1, width_ratios=[1.0] * n + [0.06], height_ratios=[1.0, 1.25],
                              wspace=0.35, hspace=0.35, left=0.06, right=0.94, bottom=0.1, top=0.93)
        im = None
        for j, task in enumerate(tasks):
            ax_top = fig.add_subplot(gs[0, j])
            im = panel_forced_codes(ax_top, data, task, norm)
            if j == 0:
                ax_top.set_ylabel("extension code")
            ax_top.set_xlabel("retraction code", fontsize=5)
            ax_bot = fig.add_subplot(gs[1, j])
            panel_hand_paths(ax_bot, data, task)
            if j == 0:
                ax_bot.set_ylabel("y (m)")
                ax_bot.legend(loc="upper left", fontsize=5, handlelength=1.5)
                style.panel_label(ax_top, "A", x=-0.6, y=1.05)
                style.panel_label(ax_bot, "B", x=-0.6, y=1.0)
        cax = fig.add_subplot(gs[0, n])
        cb = fig.colorbar(im, cax=cax)
        cb.set_label("hand L1 (m)", fontsize=6)
        cb.ax.tick_params(labelsize=5)
    return fig


def numbers(data: xr.Dataset) -> list[Number]:
    """Hand L1 and the natural codes (the paper's three), and what the codes' structure costs.

    Examples
    --------
    >>> [n.paper_id for n in numbers(prepare(config=SMALL))][:3]
    ['student_compound_hand_l1', 'student_extension_codes_distinct', 'student_retraction_codes_distinct']
    """
    cond = data.attrs["conditions"]
    l1 = data["hand_l1"].values
    out = [
        Number("fig3_hand_l1_mean", NAME, "student hand L1 to the teacher, natural codes, mean of the tasks",
               float(l1.mean()), "m", paper_id="student_compound_hand_l1",
               note=f"whole trial; worst task {float(l1.max()):.4f} m; {cond}"),
        Number("fig3_extension_codes_distinct", NAME, "distinct natural extension codes over the tasks",
               float(len(set(data["natural_ext"].values.tolist()))), "codes",
               paper_id="student_extension_codes_distinct",
               note=f"natural pair = modal argmax pair; fewest directions agreeing {float(data['agreement'].min()):.2f}"),
        Number("fig3_retraction_codes_distinct", NAME, "distinct natural retraction codes over the tasks",
               float(len(set(data["natural_ret"].values.tolist()))), "codes",
               paper_id="student_retraction_codes_distinct"),
        Number("fig3_hand_l1_worst", NAME, "student hand L1, natural codes, worst task", float(l1.max()), "m"),
        Number("fig3_hand_l1_movement_hold", NAME, "student hand L1, natural codes, movement + hold epochs, mean",
               float(data["hand_l1_movement_hold"].mean()), "m"),
        Number("fig3_code_agreement_min", NAME, "fraction of directions on the natural pair, lowest task",
               float(data["agreement"].min()), "fraction"),
        Number("fig3_other_retraction_ratio", NAME,
               "natural extension code, other retraction codes: mean hand L1 / natural pair's, mean of the tasks",
               float((data["ret_swap_mean"] / data["natural_cell"]).mean()), "ratio"),
        Number("fig3_other_extension_ratio", NAME,
               "other extension codes (any retraction): mean hand L1 / natural pair's, mean of the tasks",
               float((data["ext_swap_mean"] / data["natural_cell"]).mean()), "ratio"),
        Number("fig3_shared_retraction_hand_l1", NAME,
               "hand L1 if the tasks shared two retraction codes (best pair and assignment, forced codes)",
               float(data.attrs["share_hand_l1"]), "m",
               note=f"codes z{json.loads(data.attrs['share_pair'])}; natural pairs {data.attrs['natural_hand_l1']:.4f} m"),
        Number("fig3_shared_retraction_kl_cost", NAME,
               "batch KL_z of the retraction codes (weighted by beta_z) if shared as above, minus the natural usage's",
               float(data.attrs["beta_z"] * (data.attrs["ret_kl_shared"] - data.attrs["ret_kl_natural"])), "loss",
               note=f"kl_z_over={data.attrs['kl_z_over']}, beta_z={data.attrs['beta_z']:g}; the hand loss is the L1 in m "
                    f"at weight 1"),
    ]
    return out
