r"""Tracking against transfer over training (``over_training``; not in the paper).

The paper's claim is that one network both executes the suite and composes its options for new
movements. This figure asks whether the two improve together: for each training seed of the
headline recipe it draws held-out tracking over training beside the soft two-petal transfer (Figure
6's protocol, 5 initialisation seeds) of the weights snapshotted along the way.

Sources (all shipped; nothing is optimised at figure time):

- held-out tracking: each shipped student's ``history.json`` (evaluations every 250 iterations);
- transfer at snapshots: ``data/transfer/over_training.nc``, networks ``seed<N>@<iteration>``, one
  per snapshot, each added by::

      python -m cabra_models transfer --student runs/headline/seed<N>/snapshots/iter_<IIIIII>.safetensors \
          --student-name seed<N>@<iteration> --networks student --variants soft --targets two_petal \
          --append --out data/transfer/over_training.nc

- transfer at the end of training: the shipped student's (``transfer.nc``, network ``student``)
  and the extra seeds' (``student_seeds.nc``, networks ``seed<N>``).

Panels
------
A
    Held-out hand L1 (mean over the five compound tasks) over training, one line per seed; the
    tracking bar (1e-2 m) dashed.
B
    Final soft two-petal hand L1 over training (mean and SD over the 5 initialisation seeds), one
    line per seed; the teacher's dashed.
C
    Transfer against tracking at the same iteration, every point of B whose run shipped its
    history, with Spearman's rank correlation over them.

Choices where the paper is silent
---------------------------------
- "Transfer" is the final hand L1 (after the last of 350 updates), as in Figure 6.
- Points are the snapshots that exist (every 500 iterations while the seeds trained); none is
  chosen by its transfer.

Examples
--------
>>> data = prepare()
>>> len(draw(data).axes)
3
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from scipy.stats import spearmanr

from cabra_models.experiments.transfer.results import (
    OVER_TRAINING_FILE,
    SEED_TRANSFER_FILE,
    TRANSFER_FILE,
    load_transfer,
)
from cabra_models.persistence.zoo import shipped_info, student_seeds
from figures import style
from figures.numbers import Number
from figures.paths import require

__all__ = ["OverTraining", "TRACKING_BAR", "draw", "numbers", "prepare", "transfer_points"]

log = logging.getLogger(__name__)
NAME = "over_training"
TARGET = "two_petal"
TRACKING_BAR = 1e-2  # m, held-out hand L1 on every task: the bar a shipped student is held to
COMMAND = ("python -m cabra_models transfer --student <snapshot> --student-name seed<N>@<iteration> --networks student "
           "--variants soft --targets two_petal --append --out data/transfer/over_training.nc")
_POINT = re.compile(r"^seed(\d+)@(\d+)$")


@dataclass
class OverTraining:
    """Held-out tracking per seed (``tracking``: seed -> (iterations, mean hand L1)), the transfer
    points (``points``: dims ``point``, coords ``seed`` and ``iteration``, variables ``transfer``,
    ``transfer_sd`` and ``heldout``, NaN where the run's history is not shipped), the teacher's
    final two-petal hand L1, and each shipped seed's held-out evaluation as it shipped (``shipped``:
    seed -> {"iteration", "mean", "worst"})."""

    tracking: dict[int, tuple[np.ndarray, np.ndarray]]
    points: xr.Dataset
    teacher: float
    shipped: dict[int, dict] = field(default_factory=dict)

    def spearman(self) -> tuple[float, int]:
        """Spearman's rho of transfer against tracking over the points with both, and their number."""
        ok = np.isfinite(self.points["heldout"].values)
        n = int(ok.sum())
        if n < 3:
            return float("nan"), n
        rho = spearmanr(self.points["heldout"].values[ok], self.points["transfer"].values[ok]).statistic
        return float(rho), n


def _final(ds: xr.Dataset, network: str) -> tuple[float, float]:
    """Mean and SD over the initialisation seeds of ``network``'s soft two-petal loss after the last update."""
    steps = json.loads(ds.attrs["steps_per_target"])[TARGET]
    final = ds["loss"].sel(network=network, target=TARGET, variant="soft", step=steps).values
    return float(np.mean(final)), float(np.std(final, ddof=1)) if final.size > 1 else 0.0


def _has(ds: xr.Dataset, network: str) -> bool:
    return (network in ds.network.values and TARGET in ds.target.values and "soft" in ds.variant.values
            and not bool(ds["loss"].sel(network=network, target=TARGET, variant="soft").isnull().all()))


def transfer_points(over_training: xr.Dataset | None, shipped: xr.Dataset, seeds: xr.Dataset | None,
                    final_iterations: dict[int, int]) -> list[tuple[int, int, float, float]]:
    """(seed, iteration, mean, SD) of every soft two-petal transfer of a headline seed: the snapshots'
    (networks ``seed<N>@<iteration>``) and each shipped student's at its shipped iteration
    (``student`` for the shipped seed, ``seed<N>`` for the others), sorted.

    Examples
    --------
    >>> from cabra_models.experiments.transfer import load_transfer
    >>> pts = transfer_points(None, load_transfer(), None, {0: 6750})
    >>> [(s, i) for s, i, _, _ in pts]
    [(0, 6750)]
    """
    out = []
    shipped_seed = min(final_iterations)  # data/student's own seed (student_seeds lists it first)
    if _has(shipped, "student"):
        out.append((shipped_seed, final_iterations[shipped_seed], *_final(shipped, "student")))
    for seed, iteration in final_iterations.items():
        if seeds is not None and seed != shipped_seed and _has(seeds, f"seed{seed}"):
            out.append((seed, iteration, *_final(seeds, f"seed{seed}")))
    for net in over_training.network.values.tolist() if over_training is not None else []:
        match = _POINT.match(net)
        if match is None:
            raise ValueError(f"{OVER_TRAINING_FILE}: network {net!r} is not named seed<N>@<iteration>")
        if _has(over_training, net):
            out.append((int(match[1]), int(match[2]), *_final(over_training, net)))
    return sorted(set(out))


def _tracking(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    rows = json.loads((folder / "history.json").read_text())["eval"]
    return np.array([r["iteration"] for r in rows]), np.array([r["mean"] for r in rows])


def prepare(cache_dir=None, refresh: bool = False) -> OverTraining:
    """The figure's data, read from the shipped histories and transfer files (no cache: it is quick)."""
    shipped = load_transfer(require(TRANSFER_FILE, "python -m cabra_models transfer --out data/transfer/transfer.nc"))
    folders = student_seeds()
    tracking = {seed: _tracking(folder) for seed, folder in folders.items()}
    infos = {seed: shipped_info(folder) for seed, folder in folders.items()}  # each config.json read once
    final_iterations = {seed: int(info["iteration"]) for seed, info in infos.items()}
    over = load_transfer(OVER_TRAINING_FILE) if OVER_TRAINING_FILE.exists() else None
    extra = load_transfer(SEED_TRANSFER_FILE) if SEED_TRANSFER_FILE.exists() else None
    pts = transfer_points(over, shipped, extra, final_iterations)
    heldout = []
    for seed, iteration, _, _ in pts:
        its, l1 = tracking.get(seed, (np.array([]), np.array([])))
        heldout.append(float(l1[its == iteration][0]) if np.any(its == iteration) else np.nan)
    missing = sorted({s for s, *_ in pts} - set(tracking))
    if missing:
        log.warning("%s: seeds %s have transfer points but no shipped history; panel C leaves them out", NAME, missing)
    points = xr.Dataset({"transfer": ("point", [p[2] for p in pts]), "transfer_sd": ("point", [p[3] for p in pts]),
                         "heldout": ("point", heldout)},
                        coords={"seed": ("point", [p[0] for p in pts]), "iteration": ("point", [p[1] for p in pts])})
    evaluations = {seed: {"iteration": final_iterations[seed], "mean": info["evaluation"]["mean"],
                          "worst": info["evaluation"]["worst"]} for seed, info in infos.items()}
    return OverTraining(tracking, points, _final(shipped, "teacher")[0], evaluations)


def _color(seed: int):
    return style.motif_colors(10)[seed % 10]


def panel_tracking(ax: Axes, data: OverTraining) -> None:
    """A: held-out tracking over training per seed, the bar dashed."""
    for seed, (its, l1) in data.tracking.items():
        ax.plot(its, l1, color=_color(seed), lw=1, label=f"seed {seed}")
    ax.axhline(TRACKING_BAR, color=style.BASE_COLOR, ls="--", lw=0.8)
    ax.set(yscale="log", xlabel="training iteration", ylabel="held-out hand L1 (m)", title="tracking")
    ax.legend(frameon=False, fontsize=5)


def panel_transfer(ax: Axes, data: OverTraining) -> None:
    """B: soft two-petal transfer over training per seed (mean, SD over initialisation seeds)."""
    p = data.points
    for seed in sorted(set(p.seed.values.tolist())):
        sel = p.where(p.seed == seed, drop=True)
        ax.errorbar(sel.iteration, sel["transfer"], yerr=sel["transfer_sd"], color=_color(seed), lw=1, marker="o",
                    ms=2.5, capsize=1.5, label=f"seed {seed}")
    ax.axhline(data.teacher, color=style.BASE_COLOR, ls="--", lw=0.8)
    ax.text(1.0, data.teacher, "teacher", transform=ax.get_yaxis_transform(), ha="right", va="bottom", fontsize=5,
            color=style.BASE_COLOR)
    ax.set(yscale="log", xlabel="training iteration", ylabel="two-petal hand L1 (m)", title="soft transfer")
    ax.legend(frameon=False, fontsize=5)


def panel_scatter(ax: Axes, data: OverTraining) -> None:
    """C: transfer against tracking at the same iteration."""
    p = data.points
    ok = np.isfinite(p["heldout"].values)
    for seed in sorted(set(p.seed.values[ok].tolist())):
        m = ok & (p.seed.values == seed)
        ax.scatter(p["heldout"].values[m], p["transfer"].values[m], color=_color(seed), s=8)
    rho, n = data.spearman()
    ax.set(xscale="log", yscale="log", xlabel="held-out hand L1 (m)", ylabel="two-petal hand L1 (m)",
           title=f"Spearman rho {rho:.2f} (n = {n})" if n >= 3 else f"{n} point{'s' * (n != 1)} with tracking")


def draw(data: OverTraining) -> Figure:
    """Three panels: tracking, transfer, and one against the other."""
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 2.2))
        axes = fig.subplots(1, 3, gridspec_kw={"wspace": 0.45, "left": 0.08, "right": 0.98, "bottom": 0.2,
                                               "top": 0.85})
        for ax, panel, letter in zip(axes, (panel_tracking, panel_transfer, panel_scatter), "ABC"):
            panel(ax, data)
            style.panel_label(ax, letter)
    return fig


def numbers(data: OverTraining) -> list[Number]:
    """Each shipped seed's held-out worst task against the tracking bar, each transfer point, and
    the rank correlation of transfer with tracking over them.

    Examples
    --------
    >>> ids = [n.id for n in numbers(prepare())]
    >>> ids[0], "over_training_seed0_it6750_transfer" in ids
    ('over_training_seed0_heldout_worst', True)
    """
    out = []
    for seed, ev in data.shipped.items():
        meets = "meets" if ev["worst"] <= TRACKING_BAR else "does not meet"
        out.append(Number(f"over_training_seed{seed}_heldout_worst", NAME,
                          f"seed {seed}, as shipped (iteration {ev['iteration']:,}): held-out hand L1, worst task",
                          ev["worst"], "m", note=f"{meets} the tracking bar (every task <= {TRACKING_BAR:g} m); "
                                                 f"mean of the tasks {ev['mean']:.4f} m"))
    p = data.points
    for seed, iteration, t, sd, h in zip(p.seed.values, p.iteration.values, p["transfer"].values,
                                         p["transfer_sd"].values, p["heldout"].values):
        held = f"held-out hand L1 {h:.4f} m there" if np.isfinite(h) else "its history is not shipped"
        out.append(Number(f"over_training_seed{seed}_it{iteration}_transfer", NAME,
                          f"seed {seed} at iteration {iteration:,}: soft two-petal final hand L1", float(t), "m",
                          note=f"SD {sd:.4f} over 5 initialisation seeds; {held}"))
    rho, n = data.spearman()
    if n >= 3:
        out.append(Number("over_training_spearman", NAME, "Spearman rho, transfer against held-out tracking",
                          rho, "rho", note=f"over {n} (seed, iteration) points; positive: both improve together"))
    return out
