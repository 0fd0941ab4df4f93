r"""The paper's per-trial KL, restored by fine-tuning (``per_trial_kl``; not in the paper).

The paper's student shares two retraction codes across the five compound tasks; ours gives each task
its own. The measured suspect is our batch KL_z (:data:`cabra_models.training.recipes.DEPARTURES`),
which charges only uneven use of the bank, where the paper's per-trial KL_z charges every decided
code. This figure is the experiment that settles it: the shipped student fine-tuned with the
paper's per-trial KL (recipe ``per-trial-kl``: 1,000 iterations at a constant 1e-4 from the shipped
weights, the last weights taken), shipped as ``data/ablations/per-trial-kl``::

    python -m cabra_models sweep --recipes per-trial-kl --root runs/finetune --engine none
    python -m cabra_models ship-student runs/finetune/per-trial-kl-*-seed0/checkpoint.pt \
        --dest data/ablations/per-trial-kl --half --no-snapshots
    python -m cabra_models transfer --networks student --variants soft --targets two_petal --append \
        --student data/ablations/per-trial-kl --student-name per-trial-kl --out data/transfer/ablations.nc

It joins :data:`figures.registry.FIGURES` when the fine-tune ships: ``make_all`` holds every
registered figure to render from what ships.

Panels
------
A
    Each task's natural codes on the held-out demonstrations (the modal argmax code of each segment
    over its trials, as the shipped evaluation records it), before (the shipped student) and after
    the fine-tune; the cell's number is the code, its shade how many of the task's trials agree.
B
    The fine-tune's training curves: KL_z (nats, the per-trial term it now trains) and hand L1 (m).
C
    What it costs: held-out hand L1 (mean over the tasks) and soft two-petal transfer (Figure 6's
    protocol, final hand L1, mean over 5 initialisation seeds), before and after.

Choices where the paper is silent
---------------------------------
- The fine-tune's schedule was fixed before it ran and its last weights are shown: nothing is
  selected on codes, tracking or transfer.
- "Shared" counts distinct modal retraction codes over the five tasks (paper: 2).

Examples
--------
>>> from figures.paths import MissingInput
>>> try:
...     n = len(draw(prepare()).axes)
... except MissingInput:
...     n = 3
>>> n
3
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from cabra_models.experiments.transfer.results import ABLATION_TRANSFER_FILE, TRANSFER_FILE, load_transfer
from cabra_models.persistence.zoo import ABLATIONS_DIR, STUDENT_DIR, shipped_info
from figures import style
from figures.numbers import Number
from figures.paths import require

__all__ = ["FINE_TUNED", "PerTrialKL", "draw", "numbers", "prepare"]

NAME = "per_trial_kl"
FINE_TUNED = "per-trial-kl"
COMMAND = ("python -m cabra_models sweep --recipes per-trial-kl --root runs/finetune --engine none && "
           "python -m cabra_models ship-student runs/finetune/per-trial-kl-*-seed0/checkpoint.pt "
           "--dest data/ablations/per-trial-kl --half --no-snapshots")
TRANSFER_COMMAND = ("python -m cabra_models transfer --networks student --variants soft --targets two_petal --append "
                    "--student data/ablations/per-trial-kl --student-name per-trial-kl --out data/transfer/ablations.nc")


@dataclass
class PerTrialKL:
    """The shipped student's and the fine-tune's held-out evaluations (``before``, ``after``: as in
    their ``config.json``), the fine-tune's training rows, and each one's soft two-petal transfer
    (final hand L1, mean over seeds; ``None`` where not run)."""

    before: dict
    after: dict
    train_rows: list[dict]
    transfer: dict[str, float | None]

    @property
    def tasks(self) -> list[str]:
        return list(self.before["tasks"])

    def distinct(self, which: str, code: str) -> int:
        """Distinct modal ``code`` (``"ext_code"`` or ``"ret_code"``) over the tasks, ``which`` = before/after."""
        return len({t[code] for t in getattr(self, which)["tasks"].values()})


def _final_two_petal(path: Path, network: str) -> float | None:
    if not path.exists():
        return None
    ds = load_transfer(path)
    if network not in ds.network.values or "two_petal" not in ds.target.values:
        return None
    steps = json.loads(ds.attrs["steps_per_target"])["two_petal"]
    final = ds["loss"].sel(network=network, target="two_petal", variant="soft", step=steps)
    return None if bool(final.isnull().all()) else float(final.mean())


def prepare(cache_dir=None, refresh: bool = False) -> PerTrialKL:
    """The figure's data from the shipped folders and transfer files (small: no cache)."""
    folder = require(ABLATIONS_DIR / FINE_TUNED / "config.json", COMMAND).parent
    history = json.loads((folder / "history.json").read_text())
    return PerTrialKL(before=shipped_info(STUDENT_DIR)["evaluation"], after=shipped_info(folder)["evaluation"],
                      train_rows=history["train"],
                      transfer={"before": _final_two_petal(TRANSFER_FILE, "student"),
                                "after": _final_two_petal(ABLATION_TRANSFER_FILE, FINE_TUNED)})


def panel_codes(ax: Axes, data: PerTrialKL) -> None:
    """A: natural codes per task and segment, before and after; shade = trial agreement."""
    cols = [("before", "ext"), ("before", "ret"), ("after", "ext"), ("after", "ret")]
    agree = np.array([[getattr(data, w)["tasks"][t][f"{s}_agreement"] for w, s in cols] for t in data.tasks])
    ax.imshow(agree, cmap="Blues", vmin=0, vmax=1.4, aspect="auto")
    for i, t in enumerate(data.tasks):
        for j, (w, s) in enumerate(cols):
            ax.text(j, i, f"z{getattr(data, w)['tasks'][t][f'{s}_code']}", ha="center", va="center", fontsize=6)
    ax.axvline(1.5, color="k", lw=0.8)
    for x, label in ((0.5, "shipped"), (2.5, "fine-tuned")):
        ax.text(x, -0.75, label, ha="center", va="bottom", fontsize=6)
    ax.set_xticks(range(4), ["ext.", "retr.", "ext.", "retr."])
    ax.set_yticks(range(len(data.tasks)), data.tasks)
    ax.set_title(f"retraction codes: {data.distinct('before', 'ret_code')} before, "
                 f"{data.distinct('after', 'ret_code')} after", fontsize=6, pad=16)


def panel_training(ax: Axes, data: PerTrialKL) -> None:
    """B: KL_z and hand L1 over the fine-tune."""
    it = [r["iteration"] for r in data.train_rows]
    ax.plot(it, [r["kl_z"] for r in data.train_rows], color="tab:purple", lw=1, label="KL_z (nats)")
    ax.plot(it, [r["hand_l1"] for r in data.train_rows], color="tab:blue", lw=1, label="hand L1 (m)")
    ax.set(yscale="log", xlabel="fine-tune iteration", title="per-trial KL fine-tune")
    ax.legend(frameon=False, fontsize=5)


def panel_cost(ax: Axes, data: PerTrialKL) -> None:
    """C: held-out tracking and two-petal transfer, before and after (a run not made is left out)."""
    for label, b, a, color in (("held-out tracking", data.before["mean"], data.after["mean"], "tab:blue"),
                               ("two-petal transfer", data.transfer["before"], data.transfer["after"], "tab:orange")):
        x, y = zip(*[(i, v) for i, v in enumerate((b, a)) if v is not None])
        ax.plot(x, y, color=color, marker="o", ms=3, lw=1, label=label)
    ax.set_xticks([0, 1], ["shipped", "fine-tuned"])
    ax.set(xlim=(-0.4, 1.4), yscale="log", ylabel="hand L1 (m)", title="what it costs")
    ax.legend(frameon=False, fontsize=5)


def draw(data: PerTrialKL) -> Figure:
    """Codes, training curves and costs."""
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 2.3))
        axes = fig.subplots(1, 3, gridspec_kw={"wspace": 0.5, "left": 0.13, "right": 0.98, "bottom": 0.2,
                                               "top": 0.86, "width_ratios": [1.2, 1, 0.8]})
        for ax, panel, letter in zip(axes, (panel_codes, panel_training, panel_cost), "ABC"):
            panel(ax, data)
            style.panel_label(ax, letter)
    return fig


def numbers(data: PerTrialKL) -> list[Number]:
    """What the per-trial KL shares and costs. The paper's values (two retraction codes, five
    extension codes) are Figure 3's rows: a paper id names one number of ours, so these carry it in
    their notes."""
    last = data.train_rows[-1]
    out = [Number("per_trial_kl_retraction_codes_distinct", NAME, "distinct retraction codes after the per-trial-KL fine-tune",
                  data.distinct("after", "ret_code"), "codes",
                  note=f"held-out modal codes; paper 2 (its row is Figure 3's); before it (the shipped student): "
                       f"{data.distinct('before', 'ret_code')}"),
           Number("per_trial_kl_extension_codes_distinct", NAME, "distinct extension codes after the fine-tune",
                  data.distinct("after", "ext_code"), "codes",
                  note=f"paper 5; before: {data.distinct('before', 'ext_code')}"),
           Number("per_trial_kl_heldout_mean", NAME, "held-out hand L1 after the fine-tune, mean of the tasks",
                  data.after["mean"], "m", note=f"before: {data.before['mean']:.4f} m; worst task {data.after['worst']:.4f} m"),
           Number("per_trial_kl_kl_z", NAME, "KL_z (per trial) at the fine-tune's last logged iteration",
                  last["kl_z"], "nats", note=f"iteration {last['iteration']}; ln 5 = 1.61 a segment for a decided code")]
    if data.transfer["after"] is not None:
        before = data.transfer["before"]
        out.append(Number("per_trial_kl_twopetal_final", NAME, "soft two-petal transfer after the fine-tune: final hand L1",
                          data.transfer["after"], "m", note=f"mean over 5 initialisation seeds; before: {before:.4f} m"
                          if before is not None else "mean over 5 initialisation seeds"))
    return out
