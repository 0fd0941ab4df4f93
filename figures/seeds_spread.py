"""The headline numbers over training seeds: how much of each is the recipe and how much the seed.

The paper reports one network of each kind. Every student of the headline recipe that ships
(``data/student`` and ``data/student/seeds/seed<N>``, :func:`cabra_models.persistence.zoo.student_seeds`)
is put through the same computation as the shipped student in Figures 3, 4, 5, 6 and S1 (each
figure's own ``prepare`` and ``numbers``, so a number here is the figure's number for that seed).
The numbers report prints mean, sd and n of each in the row of the shipped number.

Panels
------
One per headline number
    Each training seed as a dot (the shipped student filled black), the mean with +- 1 sd over
    seeds, the paper's value (dashed red) and, where the paper compares the student with the
    teacher, the shipped teacher's value (dotted grey; one teacher).

Choices
-------
- The teacher is the shipped one for every student (one teacher seed: its spread is not known).
- Figure 4's ranks are those training recorded at its last iteration (no weight snapshots ship
  for the extra seeds, so Figure 4C's snapshot ranks are for the shipped student only).
- Transfer (Figures 6, S1): soft policies, final hand L1, the five initialisation seeds' mean per
  training seed (``data/transfer/student_seeds.nc`` for the extra seeds, network ``seed<N>``);
  the ratio is the shipped teacher's final L1 over that student's.
- A training seed without transfer results is left out of those numbers only (n says so).

Example
-------
>>> [h.id for h in HEADLINES][:3]
['fig3_hand_l1_mean', 'fig3_extension_codes_distinct', 'fig3_retraction_codes_distinct']
"""

from __future__ import annotations

import importlib
import logging
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from cabra_models.experiments.transfer.results import SEED_TRANSFER_FILE
from figures import style
from figures.numbers import Number, load_paper_numbers
from figures.paths import CACHE_DIR, DATA_DIR, require
from figures.registry import FIGURES, one_thread_process, usable_cores

__all__ = ["HEADLINES", "SEED_TRANSFER_FILE", "Headline", "draw", "numbers", "prepare", "seed_values"]

log = logging.getLogger(__name__)

NAME = "seeds"
TRANSFER_COMMAND = ("python -m cabra_models transfer --networks student --variants soft --append "
                    "--student data/student/seeds/seed<N> --student-name seed<N> --out data/transfer/student_seeds.nc")


@dataclass(frozen=True)
class Headline:
    """One number whose spread over training seeds is reported: our id in its figure, a short
    label, the paper's id and the teacher's number to draw beside it (ids of the same figure)."""

    figure: str
    id: str
    label: str
    paper_id: str | None = None
    teacher_id: str | None = None


HEADLINES: tuple[Headline, ...] = (
    Headline("fig3", "fig3_hand_l1_mean", "compound hand L1 (m)", "student_compound_hand_l1"),
    Headline("fig3", "fig3_extension_codes_distinct", "distinct extension codes", "student_extension_codes_distinct"),
    Headline("fig3", "fig3_retraction_codes_distinct", "distinct retraction codes", "student_retraction_codes_distinct"),
    Headline("fig4", "fig4_rank_core_history", "rank, core (as recorded)", "effective_rank_core"),
    Headline("fig4", "fig4_rank_adapter_history", "rank, per adapter (as recorded)", "effective_rank_per_adapter"),
    Headline("fig4", "fig4_rank_union_history", "rank, union (as recorded)", "effective_rank_adapter_union"),
    Headline("fig4", "fig4_rank_core_uncentred_all_steps_htilde", "rank, core (h~, uncentred)", "effective_rank_core"),
    Headline("fig4", "fig4_rank_adapter_uncentred_all_steps_htilde", "rank, per adapter (h~, uncentred)",
             "effective_rank_per_adapter"),
    Headline("fig4", "fig4_rank_union_uncentred_all_steps_htilde", "rank, union (h~, uncentred)",
             "effective_rank_adapter_union"),
    Headline("fig5", "fig5_overlap_student_offdiag", "subspace overlap", "overlap_student_offdiag_mean",
             "fig5_overlap_teacher_offdiag"),
    Headline("fig5", "fig5_overlap_student_over_chance", "overlap / chance"),
    Headline("fig5", "fig5_dsa_student_offdiag", "DSA between tasks", "dsa_student_offdiag_mean",
             "fig5_dsa_teacher_offdiag"),
    Headline("fig5", "fig5_sense_difference", "DSA opposite - same sense"),
    Headline("fig6", "fig6_twopetal_soft_student_final", "two-petal transfer L1 (m)", "transfer_twopetal_student",
             "fig6_twopetal_soft_teacher_final"),
    Headline("fig6", "fig6_twopetal_soft_ratio_final", "two-petal teacher / student"),
    Headline("figS1", "figS1_butterfly_soft_student_final", "butterfly transfer L1 (m)", "transfer_butterfly_student",
             "figS1_butterfly_soft_teacher_final"),
    Headline("figS1", "figS1_butterfly_soft_ratio_final", "butterfly teacher / student", "butterfly_gap_ratio"),
)

_MODULES = {"fig3": "figures.fig3_behavior", "fig4": "figures.fig4_linear", "fig5": "figures.fig5_dsa_subspaces"}
_TARGETS = {"fig6": "two_petal", "figS1": "butterfly"}


def _figure_numbers(figure: str, folder: Path, cache_dir: Path | None, refresh: bool) -> dict[str, float]:
    """Our numbers of ``figure`` for the student shipped in ``folder`` (Figures 3, 4 and 5)."""
    mod = importlib.import_module(_MODULES[figure])
    if figure == "fig5":
        inputs = mod.rollouts(mod.Fig5Config(), cache_dir, refresh, student_folder=folder)
        data = mod.prepare(cache_dir, refresh, inputs=inputs, dsa_metric_path=None)
    else:
        data = mod.prepare(cache_dir, refresh, student_folder=folder)
    return {n.id: float(n.value) for n in mod.numbers(data)}


def _transfer_summaries() -> tuple[dict, dict | None]:
    """The shipped transfer results' summary and the extra seeds' (``None`` if not run)."""
    from cabra_models.experiments.transfer import TRANSFER_FILE, load_transfer, summarise

    shipped = summarise(load_transfer(require(TRANSFER_FILE, "python -m cabra_models transfer --out data/transfer/transfer.nc")))
    return shipped, summarise(load_transfer(SEED_TRANSFER_FILE)) if SEED_TRANSFER_FILE.exists() else None


def _transfer_numbers(seed: int, shipped_seed: int, summaries: tuple[dict, dict | None] | None = None) -> dict[str, float]:
    """The soft transfer numbers (Figures 6 and S1) of one training seed; {} if it was not run."""
    shipped, seeds = summaries or _transfer_summaries()
    if seed == shipped_seed:
        source, net = shipped, "student"
    elif seeds is not None:
        source, net = seeds, f"seed{seed}"
    else:
        return {}
    out = {}
    for fig, target in _TARGETS.items():
        final = source.get((target, "soft"), {}).get("final", {})
        if net not in final:
            continue
        tag = f"{fig}_{target.replace('_', '')}_soft"
        teacher = shipped[target, "soft"]["final"]["teacher"][0]
        out[f"{tag}_student_final"] = final[net][0]
        out[f"{tag}_teacher_final"] = teacher
        out[f"{tag}_ratio_final"] = teacher / final[net][0]
    return out


def _all_figure_numbers(seeds: dict[int, Path], cache_dir: Path | None, refresh: bool, jobs: int,
                        compute=None) -> dict[tuple[int, str], dict[str, float]]:
    """(seed, figure) -> ``compute(figure, folder, cache_dir, refresh)`` (default
    :func:`_figure_numbers`), in ``jobs`` processes of one thread each (the costliest figures first)
    when ``jobs > 1``, else here one after another."""
    compute = compute or _figure_numbers
    cost = {spec.name: spec.cost for spec in FIGURES}
    work = sorted(((seed, figure) for seed in seeds for figure in _MODULES), key=lambda k: -cost.get(k[1], 0.0))
    if jobs <= 1 or len(work) <= 1:
        out = {}
        for seed, figure in work:
            log.info("seeds: Figure %s numbers of training seed %d", figure[3:], seed)
            out[seed, figure] = compute(figure, Path(seeds[seed]), cache_dir, refresh)
        return out
    level = logging.getLogger("figures").getEffectiveLevel()
    log.info("seeds: Figures 3, 4 and 5 of %d training seeds in %d processes", len(seeds), min(jobs, len(work)))
    with ProcessPoolExecutor(min(jobs, len(work)), mp_context=multiprocessing.get_context("spawn"),
                             initializer=one_thread_process, initargs=(level,)) as pool:
        futures = {key: pool.submit(compute, key[1], Path(seeds[key[0]]), cache_dir, refresh) for key in work}
        return {key: future.result() for key, future in futures.items()}


def seed_values(seeds: dict[int, Path], cache_dir: Path | None = CACHE_DIR, refresh: bool = False,
                jobs: int = 1, compute=None) -> xr.Dataset:
    """Every headline number (and its teacher counterpart) for each training seed: a Dataset of
    ``value`` (number, seed), NaN where a seed lacks it (transfer not run).

    Parameters
    ----------
    seeds : dict
        Training seed -> folder of its shipped student (:func:`cabra_models.persistence.zoo.student_seeds`).
    jobs : int
        Processes for the figures' computations (each figure of each seed is independent, and its
        cache entry its own); 1 computes them here. The numbers do not depend on it.
    compute : callable, optional
        ``(figure, folder, cache_dir, refresh) -> {number id: value}``, a module-level function
        (it is sent to the processes); default: the figure's own ``prepare`` and ``numbers``.
    """
    from cabra_models.persistence.zoo import STUDENT_DIR, shipped_info

    shipped_seed = int(shipped_info(STUDENT_DIR)["train_config"]["seed"])
    ids = [h.id for h in HEADLINES] + [h.teacher_id for h in HEADLINES if h.teacher_id]
    value = np.full((len(ids), len(seeds)), np.nan)
    summaries = _transfer_summaries()  # read once for all seeds
    computed = _all_figure_numbers(seeds, cache_dir, refresh, jobs, compute)
    for j, seed in enumerate(seeds):
        found: dict[str, float] = {}
        for figure in _MODULES:
            found.update(computed[seed, figure])
        found.update(_transfer_numbers(seed, shipped_seed, summaries))
        value[:, j] = [found.get(i, np.nan) for i in ids]
    return xr.Dataset({"value": (("number", "seed"), value)},
                      coords={"number": ids, "seed": list(seeds),
                              "folder": ("seed", [_shown(f) for f in seeds.values()])},
                      attrs={"shipped_seed": shipped_seed})


def _shown(folder: Path) -> str:
    """A folder under ``data/`` as ``data/...``, others as they are."""
    folder = Path(folder)
    return f"data/{folder.relative_to(DATA_DIR).as_posix()}" if folder.is_relative_to(DATA_DIR) else str(folder)


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False) -> xr.Dataset:
    """The headline numbers of every shipped training seed (each figure's computation cached as that
    figure caches it, so the shipped seed's come from the figures' own caches), the seeds' figures
    side by side on the usable cores."""
    from cabra_models.persistence.zoo import student_seeds

    return seed_values(student_seeds(), cache_dir, refresh, jobs=usable_cores())


# ---------------------------------------------------------------- panels

def panel_number(ax: Axes, data: xr.Dataset, headline: Headline, paper: float | None) -> None:
    """One number: seeds as dots (the shipped one black), mean +- sd, paper dashed, teacher dotted."""
    v = data["value"].sel(number=headline.id)
    seeds = [int(s) for s in data["seed"].values]
    ok = ~np.isnan(v.values)
    x = np.linspace(-0.15, 0.15, len(seeds)) if len(seeds) > 1 else np.zeros(1)
    for xi, s, val in zip(x, seeds, v.values):
        if np.isnan(val):
            continue
        shipped = s == int(data.attrs["shipped_seed"])
        ax.plot(xi, val, "o", ms=4, color="k" if shipped else "tab:blue", mfc="k" if shipped else "none", mew=0.8)
        ax.annotate(str(s), (xi, val), xytext=(3, 0), textcoords="offset points", fontsize=4.5, va="center")
    if ok.sum() >= 2:
        m, sd = float(v.values[ok].mean()), float(v.values[ok].std(ddof=1))
        ax.errorbar(0.45, m, yerr=sd, fmt="s", ms=3.5, color="tab:blue", capsize=2, lw=0.8)
    if paper is not None:
        ax.axhline(paper, color="tab:red", ls="--", lw=0.8)
    if headline.teacher_id:
        t = data["value"].sel(number=headline.teacher_id).values
        if np.isfinite(t).any():
            ax.axhline(float(np.nanmean(t)), color="0.5", ls=":", lw=0.9)
    ax.set_xlim(-0.4, 0.7)
    ax.set_xticks([])
    ax.set_title(f"{headline.label}\n(n={int(ok.sum())})", fontsize=5.5)
    ax.tick_params(labelsize=5)


def draw(data: xr.Dataset) -> Figure:
    """All headline numbers, one small panel each (and a legend)."""
    paper = {p["id"]: p["value"] for p in load_paper_numbers()}
    cols = 6
    rows = math.ceil(len(HEADLINES) / cols)
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 1.6 * rows))
        gs = fig.add_gridspec(rows, cols, wspace=0.75, hspace=0.75, left=0.05, right=0.99, bottom=0.1, top=0.88)
        for i, h in enumerate(HEADLINES):
            panel_number(fig.add_subplot(gs[i // cols, i % cols]), data, h, paper.get(h.paper_id))
        ax = fig.add_subplot(gs[rows - 1, cols - 1])
        ax.axis("off")
        handles = [ax.plot([], [], "o", color="k", ms=4)[0], ax.plot([], [], "o", color="tab:blue", mfc="none", ms=4)[0],
                   ax.errorbar([], [], yerr=[], fmt="s", color="tab:blue", ms=3.5)[0],
                   ax.plot([], [], color="tab:red", ls="--", lw=0.8)[0], ax.plot([], [], color="0.5", ls=":", lw=0.9)[0]]
        ax.legend(handles, ["shipped student", "other training seed", "mean +- sd", "paper", "teacher (shipped)"],
                  loc="center", fontsize=5, frameon=False)
        fig.suptitle("Headline numbers over the training seeds of the shipped recipe", fontsize=7)
    return fig


def numbers(data: xr.Dataset) -> list[Number]:
    """The spread over training seeds of each headline number (reported in that number's row)."""
    out = []
    for h in HEADLINES:
        v = data["value"].sel(number=h.id)
        kept = [(int(s), float(x)) for s, x in zip(data["seed"].values, v.values) if np.isfinite(x)]
        if not kept:
            continue
        out.append(Number.spread(h.id, NAME, [x for _, x in kept],
                                 note=f"training seeds {[s for s, _ in kept]}"))
    return out

