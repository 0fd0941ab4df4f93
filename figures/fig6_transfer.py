r"""Figure 6 (``fig:transfer``): out-of-distribution two-petal transfer, soft policy.

Both networks frozen; a T x 10 logit matrix over each one's task interface (the teacher's rule
inputs, the student's adapter codes) is optimised with Adam (lr 0.1, 350 steps, softmax at
tau = 0.5) on hand L1 to the two-petal target (:mod:`cabra_models.experiments.transfer`, whose docstring lists
what each network reads). The runs are not made here: :func:`prepare` reads the shipped dataset
``data/transfer/transfer.nc`` (``python -m cabra_models transfer``), 5 initialisation seeds per
configuration. This module also holds the panels and numbers that Figures S1 (butterfly) and S4
(hard, straight-through) share.

Panels
------
A
    The target path over the movement, each 50-step segment in its own colour; open circle home,
    star the reach target.
B
    Hand L1 (whole trial, m) against optimisation step: each seed thin, the mean over seeds thick,
    teacher and student (Figure S4: smoothed, median 25 then Gaussian sigma 8, raw mean faint).
C
    Final hand paths (the policy after the last step) of the seed with the median final loss,
    teacher on top and student below, over the target (dashed).
D
    That seed's final policy over the trial (heatmap of the weights, or the one-hot argmax as
    applied for S4), teacher rule weights on top and student code weights below; vertical lines
    mark the go cue and the segment joins.

Choices where the paper is silent
---------------------------------
- Reach direction 0, delay 50, T = 200 (segments of 50 steps), no noise; the policy covers all
  300 steps of the trial; initial logits 0 + N(0, 0.01^2); loss and reported L1 over the whole
  trial (movement-only L1 is reported beside it).
- "Final" = the policy after the last update; numbers are the mean over 5 seeds (spread in the
  note); the ratio is teacher mean / student mean.
- Mixing (the paper: the student's mixing concentrates at segment transitions): the entropy
  (nats, at most ln 10 = 2.30) of each step's weights, averaged over the steps within 5 of a
  segment join (the three joins inside the movement) and over the other movement steps.
- Rules active at a time: the number of interfaces with weight >= 0.1, averaged over the
  movement steps; "dominant" steps: the largest weight >= 0.5.

Examples
--------
>>> import tempfile
>>> from figures.paths import DATA_DIR
>>> if (DATA_DIR / "transfer" / "transfer.nc").exists():
...     data = prepare(cache_dir=Path(tempfile.mkdtemp()))
...     _ = draw(data)
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from cabra_models.experiments.transfer.results import TRANSFER_FILE
from cabra_models.plant.tasks import OOD_SEGMENT_STEPS
from figures import style
from figures.numbers import Number
from figures.paths import CACHE_DIR, MissingInput, cache_file, load_verified, require, save_verified

__all__ = ["TransferFigureData", "draw", "load_transfer_figure", "mixing_stats", "numbers", "panel_loss",
           "panel_path", "panel_policy", "panel_target", "prepare", "transfer_numbers"]

log = logging.getLogger(__name__)
NAME = "fig6"
CACHE_VERSION = 1
COMMAND = "python -m cabra_models transfer --out data/transfer/transfer.nc"
NETWORK_COLORS = {"teacher": "0.35", "student": "#0072B2"}
RULE_LABELS = ("HReach", "HCW", "HCCW", "Sin", "SinInv", "Reach", "CW", "CCW", "F8", "F8Inv")
TRANSITION_HALF_WIDTH = 5  # steps either side of a segment join counted as "at the transition"
ACTIVE_WEIGHT = 0.1


@dataclass
class TransferFigureData:
    """One (target, variant) of the transfer dataset, as the figures draw it.

    Attributes
    ----------
    target, variant : str
    networks : list of str — ``["teacher", "student"]``
    target_path : (L+1, 2) hand target over the trial
    loss : (network, seed, n_steps+1) hand L1 of the policy after k updates
    hand : (network, seed, L+1, 2) final hand paths
    weights : (network, seed, L, K) final policies as applied
    go_step, movement_steps : int
    segment_bounds : list of int — trial steps of the segment starts and the movement end
    shown_seed : dict network -> seed index with the median final loss (panels C, D)
    summary : dict of float — every number :func:`transfer_numbers` reports
    hashes : dict network -> weights_hash of the network the data came from
    """

    target: str
    variant: str
    networks: list[str]
    target_path: np.ndarray
    loss: np.ndarray
    hand: np.ndarray
    weights: np.ndarray
    go_step: int
    movement_steps: int
    segment_bounds: list[int]
    shown_seed: dict[str, int]
    summary: dict[str, float]
    hashes: dict[str, str] = field(default_factory=dict)

    _arrays = ("target_path", "loss", "hand", "weights")

    def save(self, path: Path) -> None:
        """Write to ``.npz`` (no pickle)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {k: getattr(self, k) for k in ("target", "variant", "networks", "go_step", "movement_steps",
                                              "segment_bounds", "shown_seed", "summary", "hashes")}
        with open(path, "wb") as f:  # a file object: numpy adds no ".npz" to a temporary's name
            np.savez(f, meta=json.dumps(meta), **{k: getattr(self, k) for k in self._arrays})

    @classmethod
    def load(cls, path: Path) -> TransferFigureData:
        """Read what :meth:`save` wrote."""
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            return cls(**meta, **{k: z[k] for k in cls._arrays})


def _entropy(w: np.ndarray) -> np.ndarray:
    """Entropy (nats) of weights (..., K) along the last axis (NaN columns ignored)."""
    w = np.nan_to_num(w, nan=0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.where(w > 0, w * np.log(w), 0.0).sum(-1)


def mixing_stats(weights: np.ndarray, go_step: int, segment_bounds: list[int],
                 half_width: int = TRANSITION_HALF_WIDTH) -> dict[str, float]:
    """How mixed a policy (seed, L, K) is over the movement: mean entropy at segment joins and within
    segments, interfaces with weight >= 0.1 per step, and the fraction of steps one interface holds
    at least half the weight.

    Examples
    --------
    >>> w = np.zeros((1, 300, 10)); w[..., 0] = 1.0
    >>> s = mixing_stats(w, 75, [75, 125, 175, 225, 275])
    >>> s["entropy_transition"], s["active"], s["dominant_fraction"]
    (0.0, 1.0, 1.0)
    """
    start, stop = segment_bounds[0], segment_bounds[-1]
    steps = np.arange(weights.shape[1])
    moving = (steps >= start) & (steps < stop)
    joins = np.asarray(segment_bounds[1:-1])
    near = (np.abs(steps[:, None] - joins[None]) <= half_width).any(1) & moving
    within = moving & ~near
    H = _entropy(weights)  # (seed, L)
    w = np.nan_to_num(weights[:, moving], nan=0.0)
    return {"entropy_transition": float(H[:, near].mean()), "entropy_within": float(H[:, within].mean()),
            "active": float((w >= ACTIVE_WEIGHT).sum(-1).mean()),
            "dominant_fraction": float((w.max(-1) >= 0.5).mean())}


def _summary(loss: np.ndarray, hand: np.ndarray, weights: np.ndarray, target_path: np.ndarray, networks, go: int,
             T: int, bounds: list[int]) -> dict[str, float]:
    from cabra_models.experiments.transfer import smooth_curve

    out: dict[str, float] = {}
    n = loss.shape[-1] - 1
    for i, net in enumerate(networks):
        final, last50, best = loss[i, :, n], loss[i, :, n - min(49, n):].mean(-1), loss[i].min(-1)
        moving = np.abs(hand[i, :, go + 1:go + 1 + T] - target_path[None, go + 1:go + 1 + T]).sum(-1).mean(-1)
        for key, v in (("final", final), ("last50", last50), ("best", best), ("movement", moving)):
            out[f"{net}_{key}"] = float(v.mean())
            out[f"{net}_{key}_std"] = float(v.std(ddof=1)) if v.size > 1 else 0.0
        out[f"{net}_best_smoothed"] = float(smooth_curve(loss[i]).min(-1).mean())
        for key, v in mixing_stats(weights[i], go, bounds).items():
            out[f"{net}_{key}"] = v
        # the dominant interface of each segment (mean weight over its steps and the seeds)
        K = int(np.isfinite(weights[i, 0, 0]).sum())  # this network's interfaces (the rest are NaN padding)
        seg_w = [weights[i, :, a:b, :K].mean(axis=(0, 1)) for a, b in itertools.pairwise(bounds)]
        for k, w in enumerate(seg_w):
            out[f"{net}_segment{k + 1}_code"] = float(np.argmax(w))
    if {"teacher", "student"} <= set(networks):
        for key in ("final", "last50", "best", "movement"):
            out[f"ratio_{key}"] = out[f"teacher_{key}"] / out[f"student_{key}"]
    return out


def load_transfer_figure(name: str, target: str, variant: str, cache_dir: Path | None = CACHE_DIR,
                         refresh: bool = False, path: Path = TRANSFER_FILE,
                         partial: bool = False) -> TransferFigureData:
    """The cached :class:`TransferFigureData` of one (target, variant) of the transfer dataset at ``path``.

    The cache is keyed by the dataset file's SHA-256, so new results give a new cache entry. A file
    is built in parts, so a network may lack the runs asked for: by default that raises
    :class:`~figures.paths.MissingInput` naming the command that makes them; with ``partial=True``
    the networks that did run are kept and the others left out (logged, and absent from
    ``networks``), and only a (target, variant) that no network ran raises.
    """
    path = require(path, COMMAND)
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    key = {"target": target, "variant": variant, "file": digest, "version": CACHE_VERSION,
           **({"partial": True} if partial else {})}
    cached = cache_file(name, key, cache_dir) if cache_dir is not None else None
    hit = load_verified(cached, TransferFigureData.load) if cached is not None and not refresh else None
    if hit is not None:
        log.debug("%s: cache %s", name, cached)
        return hit
    from cabra_models.experiments.transfer import load_transfer

    ds = load_transfer(path)
    absent = list(ds.network.values) if (target not in ds.target.values or variant not in ds.variant.values) else \
        [n for n in ds.network.values.tolist()
         if bool(ds["loss"].sel(network=n, target=target, variant=variant).isnull().all())]
    if absent and (not partial or len(absent) == ds.sizes["network"]):  # runs not made (yet): built in parts
        raise MissingInput(f"{path} [{', '.join(absent)}, {target}, {variant}]",
                           f"{COMMAND} --append --networks {' '.join(absent)} --targets {target} --variants {variant}")
    if absent:
        log.warning("%s: %s has no %s %s runs of %s; drawing the others", name, path, variant, target,
                    ", ".join(absent))
        ds = ds.drop_sel(network=absent)
    n = json.loads(ds.attrs["steps_per_target"])[target]
    sel = ds.sel(target=target, variant=variant)
    networks = sel.network.values.tolist()
    loss = sel["loss"].isel(step=slice(0, n + 1)).transpose("network", "seed", "step").values.astype(np.float64)
    hand = sel["hand"].transpose("network", "seed", "sample", "xy").values.astype(np.float64)
    weights = sel["weights"].transpose("network", "seed", "trial_step", "interface").values.astype(np.float64)
    target_path = sel["target_path"].values.astype(np.float64)
    go, T = int(ds.attrs["go_step"]), int(ds.attrs["movement_steps"])
    bounds = [int(b) for b in json.loads(ds.attrs["segment_bounds"])]
    final = loss[:, :, -1]
    shown = {net: int(np.argsort(final[i])[(final.shape[1] - 1) // 2]) for i, net in enumerate(networks)}
    data = TransferFigureData(
        target=target, variant=variant, networks=networks, target_path=target_path, loss=loss, hand=hand,
        weights=weights, go_step=go, movement_steps=T, segment_bounds=bounds, shown_seed=shown,
        summary=_summary(loss, hand, weights, target_path, networks, go, T, bounds),
        hashes={net: ds.attrs.get(f"weights_hash_{net}", "") for net in networks})
    if cached is not None:
        save_verified(cached, data.save)
    return data


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False,
            path: Path = TRANSFER_FILE) -> TransferFigureData:
    """Figure 6's data: the two-petal, soft-policy runs of the shipped transfer dataset (cached)."""
    return load_transfer_figure(NAME, "two_petal", "soft", cache_dir, refresh, path)


# ---------------------------------------------------------------- panels

def _movement(data: TransferFigureData) -> slice:
    return slice(data.go_step + 1, data.go_step + 1 + data.movement_steps)  # samples after each movement step


def _segments(ax: Axes, xy: np.ndarray, data: TransferFigureData, **kw) -> None:
    colors = style.motif_colors(len(data.segment_bounds) - 1)
    start = data.segment_bounds[0]
    for k, (a, b) in enumerate(itertools.pairwise(data.segment_bounds)):
        ax.plot(*xy[a - start + 0:b - start + 1].T, color=colors[k], **kw)


def _frame(ax: Axes, data: TransferFigureData) -> None:
    home = data.target_path[0]
    reach = data.target_path[data.go_step + OOD_SEGMENT_STEPS]  # the end of the first segment
    ax.plot(*home, "o", mfc="white", mec="k", ms=4, zorder=5)
    ax.plot(*reach, "*", color="k", ms=6, zorder=5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for side in ("left", "bottom"):
        ax.spines[side].set_visible(False)


def panel_target(ax: Axes, data: TransferFigureData) -> None:
    """A: the target path over the movement, one colour per segment.

    Examples
    --------
    >>> fig = Figure(); panel_target(fig.add_subplot(), prepare(cache_dir=None))
    """
    path = data.target_path[_movement(data)]
    _segments(ax, path, data, lw=1.6)
    _frame(ax, data)
    ax.set_title(data.target.replace("_", "-"))


def panel_loss(ax: Axes, data: TransferFigureData) -> None:
    """B: hand L1 against optimisation step, per seed (thin) and the seed mean (thick); smoothed for
    the hard variant (median 25, Gaussian sigma 8), with the raw mean faint behind.

    Examples
    --------
    >>> fig = Figure(); panel_loss(fig.add_subplot(), prepare(cache_dir=None))
    """
    from cabra_models.experiments.transfer import smooth_curve

    steps = np.arange(data.loss.shape[-1])
    hard = data.variant == "hard"
    for i, net in enumerate(data.networks):
        col = NETWORK_COLORS.get(net, "k")
        curves = smooth_curve(data.loss[i]) if hard else data.loss[i]
        if hard:
            ax.plot(steps, data.loss[i].mean(0), color=col, lw=0.4, alpha=0.3)
        for c in curves:
            ax.plot(steps, c, color=col, lw=0.4, alpha=0.5)
        ax.plot(steps, curves.mean(0), color=col, lw=1.4,
                label=f"{net} {data.summary[f'{net}_final']:.3f}" if not hard else
                f"{net} {data.summary[f'{net}_last50']:.3f} (last 50)")
    ax.set_yscale("log")
    ax.set_xlim(0, steps[-1])
    ax.set_xlabel("optimisation step")
    ax.set_ylabel("hand L1 (m)")
    ax.set_title("hard, smoothed" if hard else "soft policy", loc="left")
    ax.legend(loc="upper right")


def panel_path(ax: Axes, data: TransferFigureData, network: str) -> None:
    """C: ``network``'s final hand path (the seed with the median final loss) over the target.

    Examples
    --------
    >>> fig = Figure(); panel_path(fig.add_subplot(), prepare(cache_dir=None), "student")
    """
    i = data.networks.index(network)
    s = data.shown_seed[network]
    mov = _movement(data)
    ax.plot(*data.target_path[mov].T, color="0.75", lw=0.8, ls="--", zorder=1)
    _segments(ax, data.hand[i, s, mov], data, lw=1.1)
    _frame(ax, data)
    final = data.loss[i, s, -1]
    ax.set_title(f"{network}: {final:.3f} m", color=NETWORK_COLORS.get(network, "k"))


def panel_policy(ax: Axes, data: TransferFigureData, network: str) -> None:
    """D: ``network``'s final policy over the trial (weights, or the one-hot as applied), one row per
    interface; the go cue and the segment joins marked.

    Examples
    --------
    >>> fig = Figure(); _ = panel_policy(fig.add_subplot(), prepare(cache_dir=None), "teacher")
    """
    i = data.networks.index(network)
    w = data.weights[i, data.shown_seed[network]]  # (L, K)
    K = int(np.isfinite(w[0]).sum())
    im = ax.imshow(w[:, :K].T, aspect="auto", origin="lower", cmap="magma_r", vmin=0, vmax=1,
                   interpolation="nearest", extent=(-0.5, w.shape[0] - 0.5, -0.5, K - 0.5))
    for b in data.segment_bounds:
        ax.axvline(b - 0.5, color="0.5", lw=0.5, ls=":")
    labels = RULE_LABELS[:K] if network == "teacher" else [f"z{k}" for k in range(K)]
    ax.set_yticks(range(K))
    ax.set_yticklabels(labels, fontsize=4.5)
    ax.set_ylabel("rule" if network == "teacher" else "code")
    ax.set_title(f"{network} {'argmax' if data.variant == 'hard' else 'weights'}", loc="left")
    return im


def draw(data: TransferFigureData) -> Figure:
    """The transfer figure of ``data``: target (A), loss (B), final paths (C), final policies (D).

    Examples
    --------
    >>> len(draw(prepare(cache_dir=None)).axes)
    7
    """
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 3.2))
        gs = fig.add_gridspec(2, 4, width_ratios=[0.9, 1.2, 0.8, 1.8], wspace=0.7, hspace=0.55,
                              left=0.02, right=0.93, bottom=0.13, top=0.88)
        ax_a = fig.add_subplot(gs[:, 0])
        ax_b = fig.add_subplot(gs[:, 1])
        panel_target(ax_a, data)
        panel_loss(ax_b, data)
        axes_c, axes_d = [], []
        im = None
        for row, net in enumerate(data.networks[:2]):
            ax_c = fig.add_subplot(gs[row, 2])
            ax_d = fig.add_subplot(gs[row, 3])
            panel_path(ax_c, data, net)
            im = panel_policy(ax_d, data, net)
            axes_c.append(ax_c)
            axes_d.append(ax_d)
        axes_d[-1].set_xlabel("trial step")
        if im is not None:
            cax = fig.add_axes((0.945, 0.2, 0.008, 0.6))
            fig.colorbar(im, cax=cax, label="weight")
        for ax, letter in zip((ax_a, ax_b, axes_c[0], axes_d[0]), "ABCD"):
            style.panel_label(ax, letter, x={"A": 0.0, "B": -0.3, "C": -0.25, "D": -0.15}[letter],
                              y={"A": 1.06, "B": 1.06, "C": 1.12, "D": 1.12}[letter])
    return fig


def transfer_numbers(data: TransferFigureData, figure: str, ids: dict[str, str]) -> list[Number]:
    """The numbers of one transfer figure: ``ids`` maps our summary keys (``teacher_final``,
    ``ratio_best``, ...) to paper ids; the mixing statistics are ours only."""
    s, n_seeds = data.summary, data.loss.shape[1]
    tag = f"{data.target.replace('_', '')}_{data.variant}"
    what = {"final": "final hand L1 (whole trial)", "last50": "mean hand L1 over the last 50 steps",
            "best": "best hand L1 (minimum over raw steps)", "movement": "final hand L1 over the movement only"}
    out = []
    for key, paper_id in ids.items():
        if key.startswith("ratio_"):
            metric = key[len("ratio_"):]
            out.append(Number(f"{figure}_{tag}_ratio_{metric}", figure, f"teacher / student, {what[metric]}",
                              s[key], "ratio", paper_id=paper_id, note=f"ratio of the means over {n_seeds} seeds"))
            continue
        net, metric = key.split("_", 1)
        out.append(Number(f"{figure}_{tag}_{key}", figure, f"{data.target} {data.variant} transfer, {net}: {what[metric]}",
                          s[key], "m", paper_id=paper_id,
                          note=f"mean over {n_seeds} seeds, std {s[key + '_std']:.4f}"))
    for net in data.networks:
        out.append(Number(f"{figure}_{tag}_{net}_movement", figure,
                          f"{data.target} {data.variant}, {net}: final hand L1 over the movement only",
                          s[f"{net}_movement"], "m", note=f"mean over {n_seeds} seeds"))
        if data.variant == "soft":
            out += [
                Number(f"{figure}_{tag}_{net}_entropy_transition", figure,
                       f"{net} policy entropy within {TRANSITION_HALF_WIDTH} steps of a segment join",
                       s[f"{net}_entropy_transition"], "nats", note="max ln 10 = 2.30; mean over seeds"),
                Number(f"{figure}_{tag}_{net}_entropy_within", figure,
                       f"{net} policy entropy on the other movement steps",
                       s[f"{net}_entropy_within"], "nats", note="mean over seeds"),
                Number(f"{figure}_{tag}_{net}_active", figure,
                       f"{net}: interfaces with weight >= {ACTIVE_WEIGHT} per movement step",
                       s[f"{net}_active"], "count", note="mean over movement steps and seeds"),
                Number(f"{figure}_{tag}_{net}_dominant_fraction", figure,
                       f"{net}: fraction of movement steps with one interface >= 0.5",
                       s[f"{net}_dominant_fraction"], "fraction"),
            ]
        for k in range(len(data.segment_bounds) - 1):
            out.append(Number(f"{figure}_{tag}_{net}_segment{k + 1}_code", figure,
                              f"{net}: interface with the largest mean weight in segment {k + 1}",
                              s[f"{net}_segment{k + 1}_code"], "index",
                              note="rule index (teacher) or code (student); mean over seeds"))
    return out


def numbers(data: TransferFigureData) -> list[Number]:
    """Two-petal soft transfer: final L1 of each network (the paper's ~0.04 and ~0.005), the ratio,
    and how mixed each policy is.

    Examples
    --------
    >>> [n.paper_id for n in numbers(prepare(cache_dir=None))][:2]
    ['transfer_twopetal_teacher', 'transfer_twopetal_student']
    """
    return transfer_numbers(data, NAME, {"teacher_final": "transfer_twopetal_teacher",
                                         "student_final": "transfer_twopetal_student", "ratio_final": None})
