r"""Figure S3 (``fig:adapter-ablation``): is the adapter bank needed? Learning curves of every ablation.

The paper's claim (§3.1.2): removing the adapters, or replacing them with one shared modulator,
"prevents the network from effectively learning". Every student of the recipe ships with its
training history (held-out hand L1 to the teacher per task every 250 iterations: 32 test
directions x 3 delays, natural codes): the shipped headline student and the ablations of
:data:`cabra_models.training.recipes.ABLATIONS` under ``data/ablations/<name>`` (``K = 1``: ``one-adapter``;
no adapter bank: ``no-adapters``; and the auxiliary-loss and schedule students of Figure S2).
Nothing is trained here.

Panels
------
A
    Held-out hand L1 (mean of the five tasks) against training iteration, one line per shipped
    configuration, the S3 ones (K = 1, no adapters) drawn thick; the 1e-2 m bar dotted. Configurations
    not shipped yet are listed with the command that trains them.
B
    Final held-out hand L1 per task (the shipped evaluation of each configuration's weights), grouped
    by task, log scale.

Choices where the paper is silent
---------------------------------
- K = 1: one code for both segments, so no phase mask, no DIAYN and no KL_z (nothing to choose);
  no adapters: the decoder loss trains the LSTM recurrence, the task reaches it through its cues
  only (``cabra_models.training.recipes``).
- The ablations train the short schedule (1,800 iterations: 800 at 1e-3, a cosine to 1e-4), one
  training seed each; the K = 1 and no-adapter ones have DIAYN off (one code, or none, leaves DIAYN
  nothing to discriminate), so their reference is the No-DIAYN student of the same schedule. The
  shipped student is the headline recipe over 6,750 iterations (the same 800 at 1e-3, a slower
  cosine to 1e-4 at 4,000, then 1e-4; stopped at the first evaluation with every task under 1e-2 m).

Examples
--------
>>> len(draw(prepare(cache_dir=None)).axes)
2
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from figures import style
from figures.numbers import Number
from figures.paths import CACHE_DIR

__all__ = ["LABELS", "S3Data", "draw", "numbers", "prepare"]

log = logging.getLogger(__name__)
NAME = "figS3"
BAR = 1e-2  # m: the suite counts as learned when every task's held-out L1 is under it
#: configuration -> label; "shipped" is data/student, the others data/ablations/<name>
LABELS = {"shipped": "shipped (DIAYN on, 6,750 iterations)", "short-schedule": "DIAYN on, 1,800 iterations",
          "no-diayn": "No DIAYN, 1,800 iterations", "no-diayn-no-exc": "No DIAYN, no exc", "one-adapter": "K = 1",
          "no-adapters": "no adapters"}
S3_CONFIGS = ("one-adapter", "no-adapters")


@dataclass
class S3Data:
    """Per configuration: the history's iterations and held-out L1 (mean and per task), and the
    shipped final evaluation per task; ``missing`` lists configurations not shipped (-> command)."""

    tasks: list[str]
    iterations: dict[str, np.ndarray]
    curve: dict[str, np.ndarray]
    final: dict[str, dict[str, float]]
    missing: dict[str, str] = field(default_factory=dict)
    #: per task, the held-out L1 of the best task-blind movement (cabra_models.experiments.evaluate.task_blind_floor)
    floor: dict[str, float] = field(default_factory=dict)


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False) -> S3Data:
    """Every shipped configuration's history and final evaluation (small JSON files: no cache)."""
    from cabra_models.experiments.evaluate import shipped_task_blind_floor
    from cabra_models.persistence.checkpoint import shipped_file
    from cabra_models.persistence.zoo import ABLATIONS_DIR, STUDENT_DIR, ablation_names
    from cabra_models.plant.tasks import FULL_TASKS
    from cabra_models.training.recipes import ABLATIONS

    folders = {"shipped": STUDENT_DIR, **{n: ABLATIONS_DIR / n for n in ablation_names()}}
    data = S3Data(tasks=list(FULL_TASKS), iterations={}, curve={}, final={})
    for name in LABELS:
        if name not in folders:
            if name in ABLATIONS:
                data.missing[name] = (f"python -m cabra_models sweep --recipes {name} --seeds 0 --root "
                                      f"runs/sweeps/ablations, then ship-student <its checkpoint> --dest data/ablations/{name} "
                                      f"--half --no-snapshots")
            continue
        history = json.loads(shipped_file(folders[name], "history.json").read_text())
        info = json.loads(shipped_file(folders[name], "config.json").read_text())
        data.iterations[name] = np.array([e["iteration"] for e in history["eval"]])
        data.curve[name] = np.array([e["mean"] for e in history["eval"]])
        data.final[name] = {t: info["evaluation"]["tasks"][t]["hand_l1"] for t in FULL_TASKS}
    data.floor = shipped_task_blind_floor()["tasks"]
    return data


def panel_curves(ax: Axes, data: S3Data) -> None:
    """A: held-out mean L1 over training, per configuration.

    Examples
    --------
    >>> fig = Figure(); panel_curves(fig.add_subplot(), prepare(cache_dir=None))
    """
    colors = dict(zip(LABELS, style.motif_colors(len(LABELS))))
    for name, curve in data.curve.items():
        thick = name in S3_CONFIGS or name == "shipped"
        ax.plot(data.iterations[name], curve, color="k" if name == "shipped" else colors[name],
                lw=1.6 if thick else 0.9, marker="o", ms=2, label=LABELS[name])
    ax.axhline(BAR, color="0.4", ls=":", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("training iteration")
    ax.set_ylabel("held-out hand L1, mean of tasks (m)")
    ax.legend(loc="upper right", ncol=2, fontsize=5)  # two columns stay above the curves near 0.05 m
    if data.missing:
        ax.text(0.02, 0.02, "not shipped yet: " + ", ".join(LABELS[n] for n in data.missing),
                transform=ax.transAxes, fontsize=5, color="tab:red", va="bottom")


def panel_final(ax: Axes, data: S3Data) -> None:
    """B: final held-out L1 per task, one bar per configuration.

    Examples
    --------
    >>> fig = Figure(); panel_final(fig.add_subplot(), prepare(cache_dir=None))
    """
    colors = dict(zip(LABELS, style.motif_colors(len(LABELS))))
    names = list(data.final)
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(data.tasks))
    for i, name in enumerate(names):
        ax.bar(x + (i - (len(names) - 1) / 2) * width, [data.final[name][t] for t in data.tasks], width,
               color="k" if name == "shipped" else colors[name], label=LABELS[name])
    ax.axhline(BAR, color="0.4", ls=":", lw=0.8)
    if data.floor:
        floor = ax.hlines([data.floor[t] for t in data.tasks], x - 0.45, x + 0.45, color="tab:red", lw=1.0,
                          label="task-blind floor")
        ax.legend(handles=[floor], loc="upper left", fontsize=5)  # the configurations' legend is in A
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels([t.replace("Full", "") for t in data.tasks], rotation=30, fontsize=5)
    ax.set_ylabel("final held-out hand L1 (m)")


def draw(data: S3Data) -> Figure:
    """Learning curves (A) and final per-task L1 (B) of every shipped configuration."""
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 2.6))
        gs = fig.add_gridspec(1, 2, width_ratios=[1.2, 1.0], wspace=0.3, left=0.08, right=0.99, bottom=0.2, top=0.92)
        ax_a, ax_b = fig.add_subplot(gs[0]), fig.add_subplot(gs[1])
        panel_curves(ax_a, data)
        panel_final(ax_b, data)
        style.panel_label(ax_a, "A", x=-0.12, y=1.02)
        style.panel_label(ax_b, "B", x=-0.15, y=1.02)
    return fig


def numbers(data: S3Data) -> list[Number]:
    """Each configuration's final held-out mean and worst task, the first iteration with every task
    under 1e-2 m, and the paper's claim once both S3 students ship.

    Examples
    --------
    >>> [n.id for n in numbers(prepare(cache_dir=None))][:2]
    ['figS3_shipped_heldout_mean', 'figS3_shipped_heldout_worst']
    """
    out = []
    for name, final in data.final.items():
        vals = list(final.values())
        out.append(Number(f"figS3_{name}_heldout_mean", NAME, f"{LABELS[name]}: final held-out hand L1, mean of tasks",
                          float(np.mean(vals)), "m", note="shipped weights; 32 test directions x 3 delays"))
        out.append(Number(f"figS3_{name}_heldout_worst", NAME, f"{LABELS[name]}: final held-out hand L1, worst task",
                          float(np.max(vals)), "m"))
    if data.floor:
        out.append(Number("figS3_task_blind_floor_mean", NAME,
                          "held-out hand L1 of the best task-blind movement (per-target median of the five tasks' "
                          "teacher paths), mean of tasks", float(np.mean(list(data.floor.values()))), "m",
                          note="the floor of a student whose codes cannot tell the tasks apart: the decoder never "
                               "reads the rule"))
    if all(n in data.final for n in S3_CONFIGS):
        failed = all(max(data.final[n].values()) > BAR for n in S3_CONFIGS)
        worst = {LABELS[n]: round(max(data.final[n].values()), 4) for n in S3_CONFIGS}
        out.append(Number("figS3_claim_ablations_fail", NAME,
                          "K = 1 and no adapters fail to learn the suite (some task above 1e-2 m at the end)",
                          float(failed), "1 = supported", note=f"worst task {worst}"))
    return out
