r"""Figure S2 (``fig:auxloss-ablation``): the auxiliary losses and transfer.

Students of one recipe but for the auxiliary losses and the schedule, each put through the soft
two-petal (350 steps) and butterfly (600 steps) transfer of Figure 6 (:mod:`figures.fig6_transfer`,
same protocol, 5 initialisation seeds): the paper's full configuration (DIAYN on), which is our
shipped headline student (``data/student``, 6,750 iterations), the same recipe on the short
schedule's 1,800 iterations (``data/ablations/short-schedule``), the paper's "No DIAYN"
(``data/ablations/no-diayn``) and "No DIAYN, no exc" (also no excitation loss,
``data/ablations/no-diayn-no-exc``); :mod:`cabra_models.training.recipes` defines each. The runs are not
made here: the shipped student's are in ``data/transfer/transfer.nc`` and the ablations' in
``data/transfer/ablations.nc`` (network = the ablation's name), made by::

    python -m cabra_models transfer --networks student --variants soft --append \
        --student data/ablations/<name> --student-name <name> --out data/transfer/ablations.nc

Panels
------
Top row two-petal, bottom row butterfly
    The target (one colour per 50-step segment), then each configuration's final hand path (the
    initialisation seed with the median final loss) over the target (dashed), its final hand L1
    (whole trial, mean over the 5 seeds) in the title and the teacher's in the target's title. A
    configuration whose runs are not shipped yet says so, with the command.

Choices where the paper is silent
---------------------------------
- One training seed per configuration, as the paper (the shipped student's seed spread is in the
  ``seeds`` figure); L1 printed in the panels; "final" = after the last update, as in Figure 6.
- The paper's "full" learned the suite; at 1,800 iterations ours had not (held-out 0.036 m), so
  the headline student trains 6,750 iterations (stopped on tracking, before its transfer was run)
  and the 1,800-iteration one is shown beside it.

Examples
--------
>>> len(draw(prepare(cache_dir=None)).axes)
10
"""

from __future__ import annotations

import logging
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from cabra_models.experiments.transfer.results import ABLATION_TRANSFER_FILE
from figures import style
from figures.fig6_transfer import (
    NETWORK_COLORS,
    TRANSFER_FILE,
    TransferFigureData,
    _frame,
    _movement,
    load_transfer_figure,
    panel_path,
    panel_target,
)
from figures.numbers import Number
from figures.paths import CACHE_DIR, MissingInput

__all__ = ["ABLATION_TRANSFER_FILE", "CONFIGS", "S2Data", "draw", "numbers", "prepare"]

log = logging.getLogger(__name__)
NAME = "figS2"
TARGETS = ("two_petal", "butterfly")
#: (network in the transfer results, label, the paper's name, paper id stem or None)
CONFIGS = (("student", "full (shipped), 6,750 it.", "full", "ablation_full"),
           ("short-schedule", "full, 1,800 it.", "full", None),
           ("no-diayn", "No DIAYN", "No DIAYN", None),
           ("no-diayn-no-exc", "No DIAYN, no exc", "No DIAYN, no exc", None))
COMMAND = ("python -m cabra_models transfer --networks student --variants soft --append --student "
           "data/ablations/{name} --student-name {name} --out data/transfer/ablations.nc")


@dataclass
class S2Data:
    """Per target: the shipped teacher-and-student runs, the ablations' runs (``None`` where not
    shipped), and why a configuration is missing."""

    shipped: dict[str, TransferFigureData]
    ablations: dict[str, TransferFigureData | None]
    missing: dict[str, str] = field(default_factory=dict)

    def runs(self, target: str, network: str) -> TransferFigureData | None:
        """The data holding ``network``'s runs on ``target``, or ``None``."""
        for data in (self.shipped[target], self.ablations.get(target)):
            if data is not None and network in data.networks:
                return data
        return None


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False, path: Path = TRANSFER_FILE,
            ablation_path: Path = ABLATION_TRANSFER_FILE) -> S2Data:
    """Figure S2's data: the shipped soft runs of both targets and the ablations' (cached)."""
    shipped = {t: load_transfer_figure(f"{NAME}-shipped", t, "soft", cache_dir, refresh, path) for t in TARGETS}
    ablations: dict[str, TransferFigureData | None] = {}
    missing: dict[str, str] = {}
    for t in TARGETS:
        try:
            ablations[t] = load_transfer_figure(f"{NAME}-ablations", t, "soft", cache_dir, refresh, ablation_path,
                                                 partial=True)
        except MissingInput as err:
            ablations[t] = None
            missing[t] = str(err)
    data = S2Data(shipped, ablations, missing)
    for t in TARGETS:
        for net, *_ in CONFIGS:
            if data.runs(t, net) is None:
                missing.setdefault(f"{t}/{net}", COMMAND.format(name=net))
    return data


def panel_missing(ax: Axes, data: TransferFigureData, label: str, command: str) -> None:
    """A configuration whose runs are not shipped: the target faint and the command that makes them."""
    ax.plot(*data.target_path[_movement(data)].T, color="0.85", lw=0.8, ls="--")
    _frame(ax, data)
    ax.set_title(f"{label}\nnot run yet", fontsize=6)
    ax.text(0.5, 0.02, textwrap.fill(command, 52), transform=ax.transAxes, ha="center", va="bottom",
            fontsize=3.5, family="monospace")


def draw(data: S2Data) -> Figure:
    """The 2 x 5 grid: target, full (6,750 and 1,800 iterations), No DIAYN, No DIAYN no exc; two-petal on top, butterfly below.

    Examples
    --------
    >>> [ax.get_title().splitlines()[0] for ax in draw(prepare(cache_dir=None)).axes][:2]
    ['two-petal', 'full (shipped), 6,750 it.']
    """
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 3.8))
        gs = fig.add_gridspec(len(TARGETS), 1 + len(CONFIGS), wspace=0.15, hspace=0.45, left=0.02, right=0.98,
                              bottom=0.03, top=0.86)
        for r, target in enumerate(TARGETS):
            shipped = data.shipped[target]
            ax = fig.add_subplot(gs[r, 0])
            panel_target(ax, shipped)
            # two-line titles: five columns of a double-column figure leave no room for one line each
            ax.set_title(f"{target.replace('_', '-')}\nteacher {shipped.summary['teacher_final']:.3f} m")
            for c, (net, label, _, _) in enumerate(CONFIGS, start=1):
                ax = fig.add_subplot(gs[r, c])
                runs = data.runs(target, net)
                if runs is None:
                    panel_missing(ax, shipped, label, data.missing.get(f"{target}/{net}", ""))
                    continue
                panel_path(ax, runs, net)
                ax.set_title(f"{label}\n{runs.summary[f'{net}_final']:.3f} m",
                             color=NETWORK_COLORS.get(net, "k"))
            if r == 0:
                style.panel_label(fig.axes[0], "A", x=0.0, y=1.22)
        style.panel_label(fig.axes[1 + len(CONFIGS)], "B", x=0.0, y=1.22)
        fig.suptitle("Auxiliary-loss ablation: final soft-policy paths (median of 5 initialisation seeds)",
                     fontsize=7)
    return fig


def numbers(data: S2Data) -> list[Number]:
    """Each configuration's final hand L1 on both targets (the paper's full: 0.005 and 0.011) and
    the teacher's over it.

    Examples
    --------
    >>> [n.paper_id for n in numbers(prepare(cache_dir=None))][:2]
    ['ablation_full_twopetal', None]
    """
    out = []
    for target in TARGETS:
        tag = target.replace("_", "")
        teacher = data.shipped[target].summary["teacher_final"]
        for net, label, paper_name, stem in CONFIGS:
            runs = data.runs(target, net)
            if runs is None:
                continue
            s, n_seeds = runs.summary, runs.loss.shape[1]
            out.append(Number(f"figS2_{tag}_{net}_final", NAME, f"{target} soft transfer, {label}: final hand L1",
                              s[f"{net}_final"], "m", paper_id=f"{stem}_{tag}" if stem else None,
                              note=f"the paper's '{paper_name}'; mean over {n_seeds} seeds, std {s[f'{net}_final_std']:.4f}"))
            out.append(Number(f"figS2_{tag}_{net}_teacher_ratio", NAME, f"{target}: teacher / {label}, final hand L1",
                              teacher / s[f"{net}_final"], "ratio", note="paper: all three well below the teacher"))
            # how the policy mixes its codes (Figure 6's descriptors), over the movement
            out.append(Number(f"figS2_{tag}_{net}_entropy_within", NAME,
                              f"{target}, {label}: policy entropy away from segment joins",
                              s[f"{net}_entropy_within"], "nats", note="max ln 10 = 2.30; mean over seeds"))
            out.append(Number(f"figS2_{tag}_{net}_dominant_fraction", NAME,
                              f"{target}, {label}: movement steps on which one code holds >= 0.5 of the weight",
                              s[f"{net}_dominant_fraction"], "fraction"))
    return out
