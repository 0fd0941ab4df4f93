r"""Figure 4 (``fig:linear``): emergent low-rank structure, from the shipped student.

Panels
------
A
    Held-out hand L1 to the teacher over training, one line per task and their mean (thick),
    from what training recorded (``data/student/history.json``: 32 test directions x 3 delays,
    natural argmax codes and boundary, every 250 iterations).
B
    Effective rank (fewest principal components holding 95% of the variance) over training of
    the core state, of one adapter's perturbation (averaged over adapters) and of the union of all
    ten, mean +- bootstrap standard error (10 resamples of trials) as training recorded them
    (:func:`cabra_models.experiments.evaluate.adapter_ranks`). Open markers at the last iteration: the same
    procedure recomputed now from the shipped weights (a check); dashed lines: the paper's ~30,
    ~5.5 and ~28.
C
    Not in the paper: why ours differ. The three ranks of the shipped student under each reading
    of the definition the paper leaves open (:func:`cabra_models.experiments.evaluate.rollout_ranks` on
    :func:`cabra_models.experiments.rollout.student_rollouts`, 32 test directions, delay 50), with the
    paper's values as dashed lines. Each row changes one choice from the one above it.

Choices where the paper is silent
---------------------------------
- What training recorded (panel B) is the core state h_t and, for the adapters, Delta_k(h_t) of
  every adapter on every step (used or not), every 10th step of 160 held-out trials, centred.
  ``FIGURES.md``'s default (Delta_k only on the steps where k is active, averaged over the used
  adapters) is panel C's "active only" row; it is not in the history, so panel B keeps what was
  recorded and says so.
- Bootstrap: trials resampled with replacement, n = 10; the band is the standard deviation of the
  10 resampled ranks (the bootstrap standard error of the rank), as the history stores it.
- Panel C's rows, each one change from the row above: "as recorded" (h_t, all steps, centred,
  every adapter's Delta_k on every step, every 10th step); "movement only" (the movement epoch);
  "active steps" (Delta_k only on the steps where k is active, the used adapters, every step);
  "uncentred" (the second moment instead of the variance); "all steps" (stable, delay and hold
  too); "h~_t" (the manifold of the perturbed state the readout reads, not h_t). The numbers
  report lists each row's three ranks, for the shipped weights and for each shipped weight
  snapshot (``data/student/snapshots``, float16), i.e. each definition's rank against iteration.
- The x axis is linear; our run is 6,750 iterations, the paper's 30,000.

Examples
--------
>>> data = prepare(use_cache=False, config=SMALL)
>>> len(draw(data).axes), int(data["rank_core"].size) == int(data["iteration"].size)
(3, True)
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from figures import style
from figures.numbers import Number, load_paper_numbers
from figures.paths import CACHE_DIR, cached_dataset, require, shipped_manifests

__all__ = [
    "RANK_VARIANTS",
    "SMALL",
    "Fig4Config",
    "compute",
    "draw",
    "numbers",
    "panel_hand_l1",
    "panel_rank_variants",
    "panel_ranks",
    "prepare",
]

log = logging.getLogger(__name__)
NAME = "fig4"
CACHE_VERSION = 3  # bump when compute() changes what it returns for the same inputs
KINDS = ("core", "adapter", "union")
KIND_LABELS = {"core": "core $h_t$", "adapter": r"per adapter $\Delta_k$", "union": "union of adapters"}
KIND_TEXT = {"core": "state manifold", "adapter": "per adapter", "union": "union of adapters"}
PAPER_IDS = {"core": "effective_rank_core", "adapter": "effective_rank_per_adapter",
             "union": "effective_rank_adapter_union"}
#: panel C: (label, rollout_ranks settings), each row one choice away from the row above
RANK_VARIANTS: tuple[tuple[str, str, dict], ...] = (
    ("as_recorded", "as recorded", dict(state="core", epoch=None, center=True, active_only=False, adapters="all",
                                        time_stride=10)),
    ("movement", "movement only", dict(state="core", epoch="movement", center=True, active_only=False,
                                       adapters="all", time_stride=10)),
    ("active_only", "active steps", dict(state="core", epoch="movement", center=True, active_only=True,
                                         adapters="used", time_stride=1)),
    ("uncentred", "uncentred", dict(state="core", epoch="movement", center=False, active_only=True, adapters="used",
                                    time_stride=1)),
    ("uncentred_all_steps", "all steps", dict(state="core", epoch=None, center=False, active_only=True,
                                              adapters="used", time_stride=1)),
    ("uncentred_all_steps_htilde", r"$\tilde h_t$", dict(state="hidden", epoch=None, center=False, active_only=True,
                                                          adapters="used", time_stride=1)),
)
INPUT_COMMAND = "shipped with the repository (python -m cabra_models ship-student runs/student/best.pt --dest data/student)"


@dataclass(frozen=True)
class Fig4Config:
    """What Figure 4 recomputes from the shipped weights.

    ``check_*``: the held-out set of the end-value check (training's: the 32 test directions at
    every delay, recorded with seed ``demo_seed + 1``); ``variant_*``: the rollouts of panel C.
    ``None`` means the 32 test directions.
    """

    check_directions: tuple[float, ...] | None = None
    check_delays: tuple[int, ...] = (25, 50, 75)
    variant_directions: tuple[float, ...] | None = None
    variant_delay: int = 50
    n_boot: int = 10
    seed: int = 0


#: a few trials, for examples and tests (seconds)
SMALL = Fig4Config(check_directions=(0.0, 3.0), check_delays=(50,), variant_directions=(0.0, 3.0), n_boot=2)


def _history_arrays(history: dict) -> dict[str, np.ndarray]:
    ev = history["eval"]
    if not ev:
        raise ValueError("the student history has no held-out evaluations")
    tasks = list(ev[0]["tasks"])
    out = {"iteration": np.array([e["iteration"] for e in ev]), "tasks": tasks,
           "hand_l1": np.array([[e["tasks"][t]["hand_l1"] for t in tasks] for e in ev]),
           "mean_l1": np.array([e["mean"] for e in ev])}
    for kind in KINDS:
        out[f"rank_{kind}"] = np.array([e["ranks"][f"{kind}_mean"] for e in ev])
        out[f"rank_{kind}_se"] = np.array([e["ranks"][f"{kind}_se"] for e in ev])
    return out


def compute(history: dict, student, teacher, train_config: dict, config: Fig4Config = Fig4Config(),
            snapshots: dict | None = None) -> xr.Dataset:
    """Figure 4's data: the history's curves, the end values recomputed, the rank variants.

    Parameters
    ----------
    history : dict
        A student run's history (``eval`` rows with ``tasks``, ``mean`` and ``ranks``).
    student, teacher : Student, Teacher
        The networks at the end of that history.
    train_config : dict
        The run's schedule (``demo_seed``, ``rank_time_stride``), for the end-value check.
    snapshots : dict, optional
        Iteration -> the student at that iteration (weight snapshots): panel C's definitions are
        also computed for each, so the rank against iteration is known under each definition.

    Examples
    --------
    >>> from cabra_models.networks.student import Student, StudentConfig
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> ranks = {f"{k}_{s}": 1.0 for k in KINDS for s in ("mean", "se")}
    >>> hist = {"eval": [{"iteration": 10, "tasks": {"FullReach": {"hand_l1": 0.1}}, "mean": 0.1, "ranks": ranks}]}
    >>> cfg = Fig4Config(check_directions=(0.0,), check_delays=(25,), variant_directions=(0.0,), n_boot=2)
    >>> ds = compute(hist, Student(StudentConfig(n_hidden=8)), Teacher(TeacherConfig(n_hidden=8)),
    ...              {"demo_seed": 0, "rank_time_stride": 10}, cfg)
    >>> ds["variant_rank"].dims
    ('variant', 'kind')
    """
    import torch

    from cabra_models.experiments.evaluate import adapter_ranks, evaluate_student, rollout_ranks
    from cabra_models.experiments.rollout import record_demonstrations, student_rollouts
    from cabra_models.plant.tasks import FULL_TASKS, direction_grid

    h = _history_arrays(history)
    tasks = [t for t in FULL_TASKS if t in h["tasks"]]
    with torch.no_grad():
        # the end values, by the procedure training used
        held = record_demonstrations(teacher, tasks=tasks, delays=config.check_delays,
                                     directions=direction_grid("test") if config.check_directions is None
                                     else config.check_directions,
                                     noise=False, seed=int(train_config.get("demo_seed", 0)) + 1)
        ev = evaluate_student(student, held, record=True)
        check = adapter_ranks(student, ev["rollouts"], time_stride=int(train_config.get("rank_time_stride", 10)),
                              n_boot=config.n_boot, seed=config.seed)
        ds_roll = student_rollouts(student, teacher, tasks, directions=config.variant_directions,
                                   delay_steps=config.variant_delay)
        variants = [rollout_ranks(student, ds_roll, n_boot=config.n_boot, seed=config.seed, **kw)
                    for _, _, kw in RANK_VARIANTS]
        snaps = sorted((snapshots or {}).items())
        snap_rank = np.full((len(snaps), len(RANK_VARIANTS), len(KINDS)), np.nan)
        for i, (_, snap) in enumerate(snaps):
            roll_i = student_rollouts(snap, teacher, tasks, directions=config.variant_directions,
                                      delay_steps=config.variant_delay)
            for j, (_, _, kw) in enumerate(RANK_VARIANTS):
                r = rollout_ranks(snap, roll_i, n_boot=config.n_boot, seed=config.seed, **kw)
                snap_rank[i, j] = [r[f"{k}_mean"] for k in KINDS]
    var_mean = np.array([[v[f"{k}_mean"] for k in KINDS] for v in variants])
    var_se = np.array([[v[f"{k}_se"] for k in KINDS] for v in variants])
    ds = xr.Dataset(
        {"hand_l1": (("iteration", "task"), h["hand_l1"][:, [h["tasks"].index(t) for t in tasks]]),
         "mean_l1": ("iteration", h["mean_l1"]),
         **{f"rank_{k}": ("iteration", h[f"rank_{k}"]) for k in KINDS},
         **{f"rank_{k}_se": ("iteration", h[f"rank_{k}_se"]) for k in KINDS},
         "check_rank": ("kind", np.array([check[f"{k}_mean"] for k in KINDS])),
         "check_rank_se": ("kind", np.array([check[f"{k}_se"] for k in KINDS])),
         "check_hand_l1": ("task", np.array([ev["tasks"][t]["hand_l1"] for t in tasks])),
         "variant_rank": (("variant", "kind"), var_mean),
         "variant_rank_se": (("variant", "kind"), var_se),
         "variant_adapters": ("variant", np.array([",".join(map(str, v["adapters"])) for v in variants])),
         "snapshot_rank": (("snapshot", "variant", "kind"), snap_rank)},
        coords={"iteration": h["iteration"], "task": tasks, "kind": list(KINDS),
                "snapshot": np.array([it for it, _ in snaps], dtype=int),
                "variant": [slug for slug, _, _ in RANK_VARIANTS],
                "variant_label": ("variant", [label for _, label, _ in RANK_VARIANTS])},
        attrs={"config": json.dumps(asdict(config)), "variants": json.dumps([kw for _, _, kw in RANK_VARIANTS]),
               "student_hash": ds_roll.attrs["checkpoint_hash"], "teacher_hash": ds_roll.attrs["teacher_checkpoint_hash"],
               "check_conditions": f"{len(tasks)} tasks x {len(held[next(iter(held))].direction)} directions x "
                                   f"delays {list(config.check_delays)}",
               "variant_conditions": ds_roll.attrs["conditions"]},
    )
    return ds


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False, config: Fig4Config = Fig4Config(),
            use_cache: bool = True, student_folder: Path | None = None) -> xr.Dataset:
    """Figure 4's data from the shipped student (or the shipped student in ``student_folder``) and
    teacher, cached (keyed by ``config`` and the shipped files' checksums).

    Examples
    --------
    >>> import tempfile
    >>> d = prepare(Path(tempfile.mkdtemp()), config=SMALL)
    >>> int(d["iteration"][-1])
    6750
    """
    from cabra_models.persistence.checkpoint import shipped_file
    from cabra_models.persistence.zoo import (
        STUDENT_DIR,
        TEACHER_DIR,
        load_student,
        load_student_snapshot,
        load_teacher,
        shipped_info,
        student_seeds,
        student_snapshots,
    )

    folder = Path(student_folder or STUDENT_DIR)
    require(folder / "history.json", INPUT_COMMAND)
    key = {**asdict(config), "version": CACHE_VERSION, "variants": [list(v[:2]) + [v[2]] for v in RANK_VARIANTS],
           "inputs": shipped_manifests(INPUT_COMMAND, (folder, "teacher"))}

    def build() -> xr.Dataset:
        snapshots = {it: load_student_snapshot(it, folder) for it in student_snapshots(folder)}
        history = json.loads(shipped_file(folder, "history.json").read_text())
        return compute(history, load_student(folder), load_teacher(TEACHER_DIR),
                       shipped_info(folder)["train_config"], config, snapshots=snapshots)

    data = cached_dataset(NAME, key, build, cache_dir, refresh=refresh, use_cache=use_cache)
    return with_seed_curves(data, student_seeds()) if student_folder is None else data


def with_seed_curves(data: xr.Dataset, seeds: dict[int, Path]) -> xr.Dataset:
    """``data`` with every shipped training seed's held-out mean L1 and ranks over training (from
    their histories, on ``data``'s iterations; NaN where a history has none) as ``seed_mean_l1`` and
    ``seed_rank_<kind>`` over ``train_seed``.

    Examples
    --------
    >>> d = with_seed_curves(prepare(config=SMALL).drop_dims("train_seed"), {})
    >>> d["seed_mean_l1"].dims, d.sizes["train_seed"]
    (('train_seed', 'iteration'), 0)
    """
    from cabra_models.persistence.checkpoint import shipped_file

    its = data["iteration"].values
    curves = {"mean_l1": [], **{f"rank_{k}": [] for k in KINDS}}
    for folder in seeds.values():
        h = _history_arrays(json.loads(shipped_file(folder, "history.json").read_text()))
        at = {int(i): n for n, i in enumerate(h["iteration"])}
        for name, rows in curves.items():
            rows.append([h[name][at[int(i)]] if int(i) in at else np.nan for i in its])
    shape = (len(seeds), len(its))
    from cabra_models.persistence.zoo import STUDENT_DIR

    out = data.assign({f"seed_{name}": (("train_seed", "iteration"), np.asarray(rows, dtype=float).reshape(shape))
                       for name, rows in curves.items()}).assign_coords(train_seed=list(seeds))
    out.attrs["shipped_train_seeds"] = json.dumps([s for s, f in seeds.items() if Path(f) == STUDENT_DIR])
    return out


# ---------------------------------------------------------------- panels

def _paper_ranks() -> dict[str, float]:
    by_id = {p["id"]: p["value"] for p in load_paper_numbers()}
    return {k: float(by_id[pid]) for k, pid in PAPER_IDS.items()}


def panel_hand_l1(ax: Axes, data: xr.Dataset) -> None:
    """A: held-out hand L1 per task and the mean over training (log scale).

    Examples
    --------
    >>> fig = Figure(); panel_hand_l1(fig.add_subplot(), prepare(config=SMALL))
    """
    it = data["iteration"].values
    colors = style.motif_colors(data.sizes["task"])
    for col, task in zip(colors, data["task"].values):
        ax.plot(it, data["hand_l1"].sel(task=task), color=col, lw=0.8, marker="o", ms=2, label=str(task))
    ax.plot(it, data["mean_l1"], color="k", lw=1.8, label="mean")
    if "seed_mean_l1" in data and data.sizes["train_seed"] > 1:
        seeds = data["seed_mean_l1"].values
        ax.fill_between(it, np.nanmin(seeds, axis=0), np.nanmax(seeds, axis=0), color="0.5", alpha=0.3, lw=0,
                        label=f"range, {data.sizes['train_seed']} seeds")
    ax.set_yscale("log")
    ax.set_xlabel("training iteration")
    ax.set_ylabel("held-out hand L1 (m)")
    ax.legend(ncol=2, loc="upper right", handlelength=1.2, columnspacing=0.8, fontsize=5)  # the curves fall from the upper left


def panel_ranks(ax: Axes, data: xr.Dataset) -> None:
    """B: the three effective ranks over training with bootstrap SE bands, the recomputed end
    values (open markers) and the paper's values (dashed).

    Examples
    --------
    >>> fig = Figure(); panel_ranks(fig.add_subplot(), prepare(config=SMALL))
    """
    it = data["iteration"].values
    paper = _paper_ranks()
    colors = dict(zip(KINDS, style.motif_colors(3)))
    for kind in KINDS:
        m, se = data[f"rank_{kind}"].values, data[f"rank_{kind}_se"].values
        ax.plot(it, m, color=colors[kind], label=KIND_LABELS[kind])
        ax.fill_between(it, m - se, m + se, color=colors[kind], alpha=0.3, lw=0)
        ax.plot([it[-1]], [float(data["check_rank"].sel(kind=kind))], ls="none", marker="o", ms=5, mfc="none",
                mec=colors[kind], mew=0.8)
        ax.axhline(paper[kind], color=colors[kind], ls="--", lw=0.7)
        if "seed_rank_core" in data and data.sizes["train_seed"] > 1:  # the other training seeds
            shipped = json.loads(data.attrs.get("shipped_train_seeds", "[]"))
            for s in data["train_seed"].values:
                if int(s) not in shipped:  # the shipped student is the solid line
                    ax.plot(it, data[f"seed_rank_{kind}"].sel(train_seed=s).values, color=colors[kind], lw=0.6,
                            ls=":")
    if "seed_rank_core" in data and data.sizes["train_seed"] > 1:
        ax.plot([], [], ls=":", color="0.3", lw=0.6, label="other seeds")
    ax.plot([], [], ls="none", marker="o", mfc="none", mec="0.3", label="end, from weights")
    ax.plot([], [], ls="--", color="0.3", lw=0.7, label="paper")
    ax.set_xlabel("training iteration")
    ax.set_ylabel("effective rank (95% var.)")
    # headroom above the curves for a two-column legend, which would otherwise sit on the paper's
    # dashed lines or the other seeds' dotted ones
    drawn = [data[f"{pre}rank_{k}"].values.ravel() for k in KINDS for pre in ("", "seed_") if f"{pre}rank_{k}" in data]
    top = max(float(np.nanmax(np.concatenate(drawn))), max(paper.values()))
    ax.set_ylim(0, 1.5 * top)
    ax.legend(loc="upper left", ncol=2, fontsize=5, handlelength=1.5, columnspacing=0.8)


def panel_rank_variants(ax: Axes, data: xr.Dataset) -> None:
    """C: the shipped student's three ranks under each reading of the definition, the paper's
    values dashed.

    Examples
    --------
    >>> fig = Figure(); panel_rank_variants(fig.add_subplot(), prepare(config=SMALL))
    """
    paper = _paper_ranks()
    colors = dict(zip(KINDS, style.motif_colors(3)))
    labels = [str(v) for v in data["variant_label"].values]
    y = np.arange(len(labels))
    h = 0.26
    for j, kind in enumerate(KINDS):
        ax.barh(y + (j - 1) * h, data["variant_rank"].sel(kind=kind), height=h, xerr=data["variant_rank_se"].sel(kind=kind),
                color=colors[kind], error_kw=dict(lw=0.5), label=KIND_LABELS[kind])
        ax.axvline(paper[kind], color=colors[kind], ls="--", lw=0.7)
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    ax.set_xlabel("effective rank, shipped weights")
    ax.legend(loc="lower right", fontsize=5)


def draw(data: xr.Dataset) -> Figure:
    """Figure 4: held-out L1 over training (A), ranks over training (B), rank definitions (C).

    Examples
    --------
    >>> draw(prepare(config=SMALL)).get_size_inches().round(1).tolist()
    [7.2, 2.4]
    """
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 2.4))
        gs = fig.add_gridspec(1, 3, width_ratios=[1.0, 1.0, 1.1], wspace=0.5, left=0.07, right=0.99,
                              bottom=0.17, top=0.92)
        ax_a, ax_b, ax_c = (fig.add_subplot(g) for g in gs)
        panel_hand_l1(ax_a, data)
        panel_ranks(ax_b, data)
        panel_rank_variants(ax_c, data)
        for ax, letter in zip((ax_a, ax_b, ax_c), "ABC"):
            style.panel_label(ax, letter, x=-0.2 if ax is not ax_c else -0.45, y=1.0)
    return fig


def numbers(data: xr.Dataset) -> list[Number]:
    """The end ranks (history: the paper's three), their recomputation, each rank definition, and
    the held-out L1.

    Examples
    --------
    >>> [n.paper_id for n in numbers(prepare(config=SMALL))][:3]
    ['effective_rank_core', 'effective_rank_per_adapter', 'effective_rank_adapter_union']
    """
    last = int(data["iteration"][-1])
    first = int(data["iteration"][0])
    out = []
    for kind in KINDS:
        out.append(Number(f"fig4_rank_{kind}_history", NAME,
                          f"effective rank, {KIND_TEXT[kind]}, as training recorded it at iteration {last}",
                          float(data[f"rank_{kind}"][-1]), "dims", paper_id=PAPER_IDS[kind],
                          note=f"h_t, all steps, centred, Delta_k of every adapter on every step; "
                               f"bootstrap SE {float(data[f'rank_{kind}_se'][-1]):.2f}"))
    for kind in KINDS:
        out.append(Number(f"fig4_rank_{kind}_recomputed", NAME,
                          f"effective rank, {KIND_TEXT[kind]}, training's procedure rerun on the shipped weights",
                          float(data["check_rank"].sel(kind=kind)), "dims", note=data.attrs["check_conditions"]))
        out.append(Number(f"fig4_rank_{kind}_iter{first}", NAME,
                          f"effective rank, {KIND_TEXT[kind]}, as recorded at iteration {first}",
                          float(data[f"rank_{kind}"][0]), "dims"))
    settings = json.loads(data.attrs["variants"])
    for v, kw in zip(data["variant"].values, settings):
        how = (f"{'h~_t' if kw['state'] == 'hidden' else 'h_t'}, {kw['epoch'] or 'all'} steps, "
               f"{'centred' if kw['center'] else 'uncentred'}, "
               f"{'Delta_k on its active steps, used adapters' if kw['active_only'] else 'Delta_k of every adapter on every step'}")
        for kind in KINDS:
            out.append(Number(f"fig4_rank_{kind}_{v}", NAME, f"effective rank, {KIND_TEXT[kind]}: {how}",
                              float(data["variant_rank"].sel(variant=v, kind=kind)), "dims",
                              note=data.attrs["variant_conditions"]))
    for it in data["snapshot"].values:
        for v, kw in zip(data["variant"].values, settings):
            for kind in KINDS:
                out.append(Number(f"fig4_rank_{kind}_{v}_snapshot{int(it)}", NAME,
                                  f"effective rank, {KIND_TEXT[kind]}, as '{v}' above, weight snapshot at iteration "
                                  f"{int(it)} (float16)",
                                  float(data["snapshot_rank"].sel(snapshot=it, variant=v, kind=kind)), "dims"))
    out.append(Number("fig4_hand_l1_final_mean", NAME, f"held-out hand L1 at iteration {last}, mean of the tasks",
                      float(data["mean_l1"][-1]), "m"))
    out.append(Number("fig4_hand_l1_recomputed_max_diff", NAME,
                      "largest |held-out L1 recomputed - recorded| over the tasks at the last iteration",
                      float(np.max(np.abs(data["check_hand_l1"].values - data["hand_l1"].values[-1]))), "m"))
    return out
