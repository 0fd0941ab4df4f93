r"""Figure 5 under other choices: the off-diagonal means of both networks, one row per variant.

The paper leaves open which epoch, which state, how many components and several points of the DSA
protocol Figure 5 uses (:mod:`figures.fig5_dsa_subspaces` lists its choices). Each
:class:`Variant` changes some of them from the figure's baseline; :func:`sensitivity` recomputes
both networks' overlap and DSA (exact solver) off-diagonal means and the student's same- and
opposite-sense means under each, on the figure's rollouts (:func:`figures.fig5_analysis.rollouts`).

Contract
--------
:data:`VARIANTS`
    The table's rows: the baseline (the figure's own choices: its row equals the figure's
    numbers), then the sensitivity and the protocol rows.
:func:`sensitivity`
    One dict of plain numbers per variant (``variant``, ``group``, ``m_*``, ``overlap_*``,
    ``dsa_*``, ``student_same``, ``student_opposite``, ``seconds``).
:func:`sensitivity_markdown`
    The rows as a markdown table, the paper's row first.

Command
-------
``python -m figures.fig5_sensitivity`` writes ``out/figures/fig5_sensitivity.md`` and ``.json``
from Figure 5's cached rollouts (``--only 0 3``: only those rows, into
``fig5_sensitivity_0_3.*``).

Examples
--------
>>> from figures.fig5_analysis import SMALL, rollouts
>>> row = sensitivity(*rollouts(SMALL), SMALL, VARIANTS[:1])[0]
>>> row["variant"].startswith("baseline"), row["m_teacher"], row["m_student"]
(True, 12, 25)
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import xarray as xr

from cabra_analysis import dims, dsa
from cabra_analysis.files import atomic_write_text
from cabra_analysis.rank import effective_rank
from cabra_analysis.subspace import subspace_overlap
from figures.fig5_analysis import (
    OPPOSITE_SENSE,
    SAME_SENSE,
    Fig5Config,
    offdiag_mean,
    rollouts,
    select_states,
    sense_contrast,
)
from figures.numbers import load_paper_numbers
from figures.paths import CACHE_DIR, OUT_DIR
from figures.rollout_cache import NETWORKS

__all__ = ["VARIANTS", "Variant", "main", "sensitivity", "sensitivity_markdown"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Variant:
    """One row of the sensitivity table: the baseline config with some choices changed.

    ``m="effective"`` sets each network's ``m`` to its measured 95% effective rank (mean over
    the tasks, rounded, on that variant's states). ``pca_fit``: "task" (per task, the
    baseline), "trial" (fitted on the whole trial, applied to the epoch), "shared" (one basis
    fitted on all five tasks). ``scale``: "none" or "zscore" (each component to unit
    variance). ``repeats``: keep only the first ``repeats`` noise repeats of each direction.

    Examples
    --------
    >>> VARIANTS[1].name, VARIANTS[1].overrides
    ('whole trial', (('epoch', 'trial'),))
    """

    name: str
    group: str
    overrides: tuple[tuple[str, Any], ...] = ()
    m: str | None = None
    pca_fit: str = "task"
    scale: str = "none"
    repeats: int | None = None


VARIANTS: tuple[Variant, ...] = (
    Variant("baseline (movement, rates / h~_t, m = 12 / 25)", "paper's choices"),
    Variant("whole trial", "sensitivity", (("epoch", "trial"),)),
    Variant("student h_t (core)", "sensitivity", (("student_state", "core"),)),
    Variant("m = measured 95% effective rank", "sensitivity", m="effective"),
    Variant("extension only (first 100 movement samples)", "protocol", (("epoch", "extension"),)),
    Variant("retraction only (last 100 movement samples)", "protocol", (("epoch", "retraction"),)),
    Variant("PCA fitted on the whole trial", "protocol", pca_fit="trial"),
    Variant("one PCA basis shared by the five tasks", "protocol", pca_fit="shared"),
    Variant("components z-scored", "protocol", scale="zscore"),
    Variant("32 trials (one repeat per direction)", "protocol", repeats=1),
    Variant("teacher pre-activation x", "protocol", (("teacher_state", "preactivation"),)),
    Variant("n_delays = 30", "protocol", (("n_delays", 30),)),
    Variant("rank = 50", "protocol", (("rank", 50),)),
)


def _effective_m(states: xr.DataArray) -> int:
    er = effective_rank(states, n_boot=1)
    return int(round(float(er["rank"].mean())))


def _reduce(states: xr.DataArray, base: xr.DataArray, m: int, v: Variant) -> list[np.ndarray]:
    """Per task (trials, time, m) arrays under the variant's PCA choices."""
    K = states.sizes[dims.TASK]
    X = states.values.reshape(K, -1, states.sizes[dims.TIME], states.sizes[dims.UNIT])
    fit = base.values.reshape(K, -1, base.sizes[dims.UNIT])  # samples the PCA is fitted on
    shared = None
    if v.pca_fit == "shared":
        flat = fit.reshape(-1, fit.shape[-1])
        _, _, vt = np.linalg.svd(flat - flat.mean(0), full_matrices=False)
        shared = (flat.mean(0), vt[:m].T)
    out = []
    for k in range(K):
        if shared is None:
            mu = fit[k].mean(0)
            _, _, vt = np.linalg.svd(fit[k] - mu, full_matrices=False)
            W = vt[:m].T
        else:
            mu, W = shared
        Z = (X[k] - mu) @ W  # (trials, time, m)
        if v.scale == "zscore":
            Z = Z / Z.reshape(-1, m).std(0)
        out.append(Z)
    return out


def _variant_row(teacher: xr.Dataset, student: xr.Dataset, base_config: Fig5Config,
                 v: Variant) -> dict[str, Any]:
    config = replace(base_config, **dict(v.overrides))
    row: dict[str, Any] = {"variant": v.name, "group": v.group}
    t0 = time.perf_counter()
    for ds, network in zip((teacher, student), NETWORKS):
        keep = {dims.REPEAT: slice(0, v.repeats)}
        states = select_states(ds, network, config).isel(keep)
        m = _effective_m(states) if v.m == "effective" else config.m(network)
        fit_states = (select_states(ds, network, replace(config, epoch="trial")).isel(keep)
                      if v.pca_fit == "trial" else states)
        reduced = _reduce(states, fit_states, m, v)
        ov = subspace_overlap(states, m)
        D = dsa.compare(dict(zip(list(states[dims.TASK].values), reduced)),
                        n_delays=config.n_delays, rank=min(config.rank, config.n_delays * m),
                        score_method=config.score_method, progress=False)
        row[f"m_{network}"] = m
        row[f"overlap_{network}"] = offdiag_mean(ov)
        row[f"dsa_{network}"] = offdiag_mean(D)
        if network == "student":
            sc = sense_contrast(D)
            row["student_same"], row["student_opposite"] = sc["same"], sc["opposite"]
    row["seconds"] = time.perf_counter() - t0
    log.info("fig5 sensitivity: %s in %.0f s", v.name, row["seconds"])
    return row


def sensitivity(teacher: xr.Dataset, student: xr.Dataset, config: Fig5Config = Fig5Config(),
                variants: Sequence[Variant] = VARIANTS) -> list[dict[str, Any]]:
    """Off-diagonal means (overlap, DSA with the exact solver) of both networks per variant.

    Returns
    -------
    list of dict
        One row per variant: ``variant``, ``group``, ``m_*``, ``overlap_*``, ``dsa_*``,
        ``student_same``, ``student_opposite``, ``seconds``.
    """
    return [_variant_row(teacher, student, config, v) for v in variants]


def sensitivity_markdown(rows: list[dict[str, Any]], paper: dict[str, float] | None = None) -> str:
    """The rows as a markdown table (values to 3-4 digits), with the paper's row first.

    Examples
    --------
    >>> print(sensitivity_markdown([]))
    | variant | m (T / S) | overlap T | overlap S | DSA T | DSA S | S same-sense | S opposite-sense |
    |---|---|---|---|---|---|---|---|
    """
    head = ("| variant | m (T / S) | overlap T | overlap S | DSA T | DSA S | S same-sense | "
            "S opposite-sense |")
    lines = [head, "|" + "---|" * 8]
    if paper:
        lines.append(f"| paper | 12 / 25 | {paper['ov_t']:.2f} | {paper['ov_s']:.2f} | "
                     f"{paper['dsa_t']:.2f} | {paper['dsa_s']:.2f} | {paper['same']:.2f} | "
                     f"{paper['opp']:.2f} |")
    for r in rows:
        lines.append(f"| {r['variant']} | {r['m_teacher']} / {r['m_student']} | "
                     f"{r['overlap_teacher']:.3f} | {r['overlap_student']:.3f} | "
                     f"{r['dsa_teacher']:.4f} | {r['dsa_student']:.4f} | {r['student_same']:.4f} | "
                     f"{r['student_opposite']:.4f} |")
    return "\n".join(lines)


def _paper_row() -> dict[str, float]:
    """The paper's values of the table's columns."""
    pn = {e["id"]: e["value"] for e in load_paper_numbers()}
    return dict(ov_t=pn["overlap_teacher_offdiag_mean"], ov_s=pn["overlap_student_offdiag_mean"],
                dsa_t=pn["dsa_teacher_offdiag_mean"], dsa_s=pn["dsa_student_offdiag_mean"],
                same=np.mean([pn[i] for _, _, i in SAME_SENSE]),
                opp=np.mean([pn[i] for _, _, i in OPPOSITE_SENSE]))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m figures.fig5_sensitivity``: the table of off-diagonal means under each variant."""
    p = argparse.ArgumentParser(prog="python -m figures.fig5_sensitivity",
                                description="Figure 5's off-diagonal means under other choices -> "
                                            "OUT/fig5_sensitivity.{md,json}.")
    p.add_argument("--cache", type=Path, default=CACHE_DIR, help="cache folder (rollouts)")
    p.add_argument("--out", type=Path, default=OUT_DIR, help="folder for the table")
    p.add_argument("--only", nargs="+", metavar="N", type=int, help="only these variant rows (0 = baseline)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    logging.getLogger("figures").setLevel(logging.INFO)
    config = Fig5Config()
    teacher, student = rollouts(config, args.cache)
    variants = VARIANTS if args.only is None else [VARIANTS[i] for i in args.only]
    rows = sensitivity(teacher, student, config, variants)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "fig5_sensitivity" if args.only is None else "fig5_sensitivity_" + "_".join(map(str, args.only))
    md = sensitivity_markdown(rows, _paper_row())
    atomic_write_text(args.out / f"{stem}.md", md + "\n")
    atomic_write_text(args.out / f"{stem}.json", json.dumps(rows, indent=1) + "\n")
    sys.stdout.write(md + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
