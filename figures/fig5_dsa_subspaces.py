r"""Figure 5 (``fig:dsa-subspaces``): teacher vs student dynamics (DSA) and geometry (overlap).

A 2 x 2 grid of 5 x 5 task x task matrices over the five compound tasks: DSA distance on top
(lower: more similar dynamics), principal-subspace overlap below (mean cos^2 of the principal
angles; higher: more shared geometry), the teacher (``m = 12``) left and the student
(``m = 25``) right. Each DSA cell shows our exact solver (:func:`cabra_analysis.dsa.compare`,
the colour) and, below it in parentheses, dsa-metric 2.0.2 on the same reduced data
(``backend="dsa-metric"``), read from ``data/dsa_metric/fig5_dsa_metric.nc``. The overlap colour
bar marks the chance overlap of random ``m``-subspaces of R^256 for both ``m``
(:func:`cabra_analysis.subspace.random_overlap_baseline`, 10,000 pairs).

Data
----
- Teacher: the shipped teacher's rates ``h = softplus(x)``
  (:func:`cabra_models.experiments.rollout.teacher_rollouts`, ``noise=True``: its training noise makes the
  four repeats differ).
- Student: the shipped student's perturbed state ``h~_t`` (what its readout reads), from
  :func:`cabra_models.experiments.rollout.student_rollouts` with ``noise=True`` (the teacher's training noise
  in the demonstrations the student's encoder reads, so the repeats differ); its core state
  ``h_t`` is recorded too (``variable core``) and used in the sensitivity table.
- 128 trials per task: the 32 test directions x 4 noise repeats, delay 50, 200-step movement;
  movement-epoch samples only (the 200 samples after the go cue, as the rollouts' ``epoch``
  coordinate marks them), each task PCA-reduced on its own (centred over its trials and time) to
  ``m`` dims; DSA with ``n_delays=90`` (the paper's lag p = 90), HAVOK rank 150,
  ``score_method="euclidean"``.

Choices where the paper is silent
---------------------------------
- Movement epoch, per-task PCA, teacher rates, student ``h~_t``; repeats = noise seeds with each
  network's training noise on (the student's through its demonstrations).
- Off-diagonal means over all 20 ordered pairs (our DSA is symmetric; dsa-metric's too, it
  scores each unordered pair once).
- The rotational-sense claim is tested with the paper's own pairs: same sense CW-F8Inv and
  CCW-Reach, opposite sense CW-CCW and CCW-F8Inv; the contrast is the mean of the opposite
  pairs minus the mean of the same pairs, its spread a bootstrap over trials (``n_boot``
  resamples of each task's 128 trials with replacement, seeded).
- Colour scales: one DSA scale shared by teacher and student (so their levels compare), overlap
  on [0, 1].

Commands
--------
``OMP_NUM_THREADS=1 python -m figures.fig5_dsa_metric`` reruns dsa-metric on these rollouts
(minutes, ~3.5 GB) and writes ``data/dsa_metric/fig5_dsa_metric.nc``
(:mod:`figures.fig5_dsa_metric`); ``prepare()`` refuses that file, naming this command, if the
weights or conditions it was computed from (a hash in its attrs) or its rollouts (a numeric
fingerprint, to 1e-4) are not these. ``python -m figures.fig5_sensitivity`` writes the table of
off-diagonal means under other choices (epoch, state, ``m``, the protocol's other open points;
:mod:`figures.fig5_sensitivity`); ``python -m figures.fig5_bench`` times ``prepare()`` from cached
rollouts. The parameters, the state selection and the rotational-sense pairs are in
:mod:`figures.fig5_analysis`, the cached rollouts in :mod:`figures.rollout_cache`.

Examples
--------
>>> Fig5Config().m_teacher, Fig5Config().m_student, Fig5Config().rank
(12, 25, 150)
>>> data = prepare(config=SMALL, dsa_metric_path=None)  # a few trials of the shipped models
>>> len(draw(data).axes), data.matrices["dsa_student"].shape
(6, (5, 5))
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from cabra_analysis import dims
from cabra_analysis.subspace import random_overlap_baseline, subspace_overlap
from figures import style
from figures.fig5_analysis import (
    NAME,
    OPPOSITE_SENSE,
    SAME_SENSE,
    SHORT,
    SMALL,
    STATE_NAMES,
    Fig5Config,
    bootstrap_sense,
    dsa_matrix,
    inputs_key,
    offdiag_mean,
    pair_value,
    rollouts,
    select_states,
    sense_contrast,
)
from figures.fig5_dsa_metric import DSA_METRIC_FILE, load_dsa_metric
from figures.numbers import Number, load_paper_numbers
from figures.paths import CACHE_DIR, cache_file, load_verified, save_verified
from figures.rollout_cache import NETWORKS, fingerprint, inputs_hash, weights_key

__all__ = ["SMALL", "Fig5Config", "Fig5Data", "attach_dsa_metric", "compute", "draw", "numbers", "panel_dsa",
           "panel_overlap", "prepare", "rollouts"]

log = logging.getLogger(__name__)
CACHE_VERSION = 2  # bump when compute() changes what it returns for the same config (2: the bootstrap on one BLAS thread an item)


# ---------------------------------------------------------------------------- the matrices

@dataclass
class Fig5Data:
    """Everything Figure 5 draws and reports (what :func:`prepare` computes and caches).

    Attributes
    ----------
    config : Fig5Config
    matrices : xarray.Dataset
        ``dsa_teacher``, ``dsa_student`` (ours), ``dsa_metric_teacher``, ``dsa_metric_student``
        (NaN when not available), ``overlap_teacher``, ``overlap_student``; dims (task,
        task_other). Attrs: ``chance_teacher``, ``chance_student`` (sampled means),
        ``chance_q95_*``, ``dsa_metric_status`` and the timings.
    boot : xarray.Dataset
        :func:`figures.fig5_analysis.bootstrap_sense` of the student.
    """

    config: Fig5Config
    matrices: xr.Dataset
    boot: xr.Dataset
    timings: dict[str, float] = field(default_factory=dict)

    def save(self, path: Path) -> None:
        """Write to one netCDF file (groups ``matrices`` and ``boot``)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        m = self.matrices.assign_attrs(config=json.dumps(asdict(self.config)),
                                       timings=json.dumps(self.timings))
        m.to_netcdf(path, engine="h5netcdf", group="matrices", mode="w")
        self.boot.to_netcdf(path, engine="h5netcdf", group="boot", mode="a")

    @classmethod
    def load(cls, path: Path) -> "Fig5Data":
        """Read what :meth:`save` wrote."""
        m = xr.load_dataset(path, engine="h5netcdf", group="matrices")
        b = xr.load_dataset(path, engine="h5netcdf", group="boot")
        cfg = json.loads(m.attrs.pop("config"))
        cfg["tasks"] = tuple(cfg["tasks"])
        timings = json.loads(m.attrs.pop("timings"))
        return cls(config=Fig5Config(**cfg), matrices=m, boot=b, timings=timings)


def compute(teacher: xr.Dataset, student: xr.Dataset, config: Fig5Config = Fig5Config(),
            progress: bool = False) -> Fig5Data:
    """The four matrices, the chance overlaps and the student's sense bootstrap.

    Parameters
    ----------
    teacher, student : xarray.Dataset
        Rollouts (:func:`rollouts`, or others in the same schema with the ``epoch`` coordinate;
        the student's with ``hidden`` and ``core``).
    config : Fig5Config

    Returns
    -------
    Fig5Data
        dsa-metric's matrices NaN (see :func:`attach_dsa_metric`).
    """
    timings: dict[str, float] = {}
    mats: dict[str, xr.DataArray] = {}
    attrs: dict[str, Any] = {}
    states = {"teacher": select_states(teacher, "teacher", config),
              "student": select_states(student, "student", config)}
    for network in NETWORKS:
        m = config.m(network)
        t0 = time.perf_counter()
        mats[f"overlap_{network}"] = subspace_overlap(states[network], m)
        chance = random_overlap_baseline(states[network].sizes[dims.UNIT], m,
                                         n_samples=config.chance_samples, seed=config.seed)
        attrs[f"chance_{network}"] = float(chance["mean"])
        attrs[f"chance_q95_{network}"] = float(chance["q95"])
        timings[f"overlap_{network}"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        mats[f"dsa_{network}"] = dsa_matrix(states[network], m, config, progress=progress)
        timings[f"dsa_{network}"] = time.perf_counter() - t0
        log.info("fig5: %s DSA (exact) in %.1f s", network, timings[f"dsa_{network}"])
        mats[f"dsa_metric_{network}"] = xr.full_like(mats[f"dsa_{network}"], np.nan)
    t0 = time.perf_counter()
    boot = bootstrap_sense(states["student"], config.m_student, config)
    timings["bootstrap_student"] = time.perf_counter() - t0
    log.info("fig5: student bootstrap (%d resamples) in %.1f s", config.n_boot,
             timings["bootstrap_student"])
    matrices = xr.Dataset({k: v.copy() for k, v in mats.items()})
    for k in matrices.data_vars:
        matrices[k].attrs = {}
    weights = weights_key(teacher, student)
    matrices.attrs = dict(attrs, dsa_metric_status="not used",
                          inputs_hash=inputs_hash(inputs_key(teacher, student, config)),
                          teacher_weights=weights["teacher_weights"], student_weights=weights["student_weights"])
    return Fig5Data(config=config, matrices=matrices, boot=boot, timings=timings)


def attach_dsa_metric(data: Fig5Data, dsa_metric: xr.Dataset | None, status: str) -> Fig5Data:
    """``data`` with dsa-metric's matrices (checked by :func:`figures.fig5_dsa_metric.load_dsa_metric`)
    in place of NaN.

    Examples
    --------
    >>> d = attach_dsa_metric(prepare(config=SMALL, dsa_metric_path=None), None, "not used")
    >>> bool(np.isnan(d.matrices["dsa_metric_teacher"]).all())
    True
    """
    mats = data.matrices.copy()
    for network in NETWORKS:
        var = f"dsa_metric_{network}"
        mats[var] = (xr.full_like(mats[f"dsa_{network}"], np.nan) if dsa_metric is None
                     else dsa_metric[network].rename(None).reindex_like(mats[f"dsa_{network}"]))
        mats[var].attrs = {}
    mats.attrs["dsa_metric_status"] = status
    return replace(data, matrices=mats)


# ---------------------------------------------------------------------------- prepare

def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False,
            config: Fig5Config = Fig5Config(), use_cache: bool = True,
            inputs: tuple[xr.Dataset, xr.Dataset] | None = None,
            dsa_metric_path: Path | None = DSA_METRIC_FILE) -> Fig5Data:
    """Figure 5's data, from the cache when it is there (keyed by config, weights and rollouts).

    Parameters
    ----------
    cache_dir : Path, optional
        Cache folder (default ``.cache/figures``): rollouts and the computed matrices.
    refresh : bool
        Recompute (the rollouts too) and overwrite the cache.
    config : Fig5Config
    use_cache : bool
        ``False`` neither reads nor writes the matrices' cache file.
    inputs : (xarray.Dataset, xarray.Dataset), optional
        Teacher and student rollouts to use instead of the shipped models' (in the schema, with
        the ``epoch`` coordinate; the student's with ``hidden`` and ``core``).
    dsa_metric_path : Path or None
        The shipped dsa-metric result (:mod:`figures.fig5_dsa_metric`); ``None`` draws without it
        (needed for conditions other than the figure's, such as :data:`SMALL`).

    Raises
    ------
    figures.paths.MissingInput
        A shipped model, or the dsa-metric file, is missing;
        :class:`~figures.rollout_cache.StaleInput` if the dsa-metric file was computed from other
        inputs.

    Examples
    --------
    >>> data = prepare(config=SMALL, dsa_metric_path=None)
    >>> data.matrices["dsa_student"].shape, data.matrices.attrs["dsa_metric_status"]
    ((5, 5), 'not used')
    """
    teacher, student = inputs if inputs is not None else rollouts(config, cache_dir, refresh)
    dm, status = None, "not used"
    if dsa_metric_path is not None:  # checked before any long work
        dm = load_dsa_metric(Path(dsa_metric_path), teacher, student, config)
        status = f"{Path(dsa_metric_path).name}, dsa-metric {dm.attrs.get('dsa_metric_version', '?')}"
    key = {**asdict(config), "inputs": inputs_hash(inputs_key(teacher, student, config)),
           "fingerprint": fingerprint(select_states(student, "student", config)).round(6).tolist(),
           "version": CACHE_VERSION}
    path = cache_file(NAME, key, cache_dir, ".nc")
    data = load_verified(path, Fig5Data.load) if use_cache and not refresh else None
    if data is None:
        data = compute(teacher, student, config)
        if use_cache:
            save_verified(path, data.save)
    return attach_dsa_metric(data, dm, status)


# ---------------------------------------------------------------------------- panels

def _labels(M: xr.DataArray) -> list[str]:
    return [SHORT.get(t, str(t)) for t in M[dims.TASK].values]


def _heatmap(ax: Axes, M: xr.DataArray, cmap: str, vmin: float, vmax: float, text,
             title: str):
    n = M.shape[0]
    im = ax.imshow(np.asarray(M), cmap=cmap, vmin=vmin, vmax=vmax, origin="upper")
    labels = _labels(M)
    ax.set_xticks(range(n), labels, rotation=45, ha="right")
    ax.set_yticks(range(n), labels)
    ax.tick_params(length=0)
    for s in ax.spines.values():
        s.set_visible(False)
    mid = 0.5 * (vmin + vmax)
    for i in range(n):
        for j in range(n):
            v = float(M[i, j])
            ax.text(j, i, text(i, j), ha="center", va="center", fontsize=4.6,
                    color="white" if (v > mid) == (cmap == "viridis_r") else "black")
    ax.set_title(title, pad=3)
    return im


def panel_dsa(ax: Axes, data: Fig5Data, network: str, vmax: float | None = None):
    """DSA between the five tasks for ``network``: ours (colour, top number) and dsa-metric's
    (in parentheses). Returns the image for a colour bar.

    Examples
    --------
    >>> im = panel_dsa(Figure().add_subplot(), prepare(config=SMALL, dsa_metric_path=None), "student")
    """
    M = data.matrices[f"dsa_{network}"]
    P = data.matrices[f"dsa_metric_{network}"]
    if vmax is None:
        vmax = float(np.nanmax([data.matrices[f"dsa_{n}"].max() for n in NETWORKS]))

    def text(i, j):
        if i == j:
            return ""
        p = float(P[i, j])
        return f"{float(M[i, j]):.3f}" + ("" if np.isnan(p) else f"\n({p:.3f})")

    m = data.config.m(network)
    return _heatmap(ax, M, "viridis_r", 0.0, vmax, text,
                    f"{network}: DSA (m = {m}), mean {offdiag_mean(M):.3f}")


def panel_overlap(ax: Axes, data: Fig5Data, network: str):
    """Principal-subspace overlap between the five tasks for ``network``. Returns the image.

    Examples
    --------
    >>> im = panel_overlap(Figure().add_subplot(), prepare(config=SMALL, dsa_metric_path=None), "teacher")
    """
    M = data.matrices[f"overlap_{network}"]
    m = data.config.m(network)
    return _heatmap(ax, M, "magma", 0.0, 1.0, lambda i, j: f"{float(M[i, j]):.2f}",
                    f"{network}: overlap (m = {m}), mean {offdiag_mean(M):.2f}")


def draw(data: Fig5Data) -> Figure:
    """Figure 5: DSA (top) and subspace overlap (bottom), teacher (left) and student (right).

    Examples
    --------
    >>> len(draw(prepare(config=SMALL, dsa_metric_path=None)).axes)
    6
    """
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN * 0.72, 5.0))
        gs = fig.add_gridspec(2, 3, width_ratios=[1, 1, 0.05], wspace=0.35, hspace=0.45,
                              left=0.1, right=0.9, bottom=0.09, top=0.93)
        vmax = float(max(data.matrices[f"dsa_{n}"].max() for n in NETWORKS))
        im = None
        for col, network in enumerate(NETWORKS):
            im = panel_dsa(fig.add_subplot(gs[0, col]), data, network, vmax)
        cb = fig.colorbar(im, cax=fig.add_subplot(gs[0, 2]))
        has_metric = bool(np.isfinite(data.matrices["dsa_metric_teacher"]).any())
        cb.set_label("DSA distance" + ("\n(dsa-metric in parentheses)" if has_metric else ""))
        for col, network in enumerate(NETWORKS):
            im = panel_overlap(fig.add_subplot(gs[1, col]), data, network)
        cax = fig.add_subplot(gs[1, 2])
        cb = fig.colorbar(im, cax=cax)
        marks = []
        for network, ls, name in zip(NETWORKS, ("--", ":"), ("dashed", "dotted")):
            c = data.matrices.attrs[f"chance_{network}"]
            cax.axhline(c, color="cyan", lw=1.2, ls=ls)
            marks.append(f"{name}: chance, m = {data.config.m(network)} ({c:.3f})")
        cb.set_label("overlap (mean cos$^2$)\n" + "\n".join(marks), fontsize=5.5)
    return fig


# ---------------------------------------------------------------------------- numbers

def _claim(id_: str, what: str, ok: bool, note: str) -> Number:
    return Number(id_, NAME, "§4.3 claim: " + what, 1.0 if ok else 0.0,
                  "supported (1) / not (0)", note=note)


def numbers(data: Fig5Data) -> list[Number]:
    """Every Figure 5 number of the paper, both solvers' DSA, and each §4.3 claim as 1/0.

    Examples
    --------
    >>> ids = [n.id for n in numbers(prepare(config=SMALL, dsa_metric_path=None))]
    >>> "fig5_dsa_student_offdiag" in ids and "fig5_claim_rotational_sense" in ids
    True
    """
    c, mt = data.config, data.matrices
    conds = (f"{c.trials_per_task} trials/task ({c.n_directions} dirs x {c.repeats} noise repeats), "
             f"delay {c.delay_steps}, {c.epoch} epoch")
    out: list[Number] = []
    ov = {n: offdiag_mean(mt[f"overlap_{n}"]) for n in NETWORKS}
    chance = {n: mt.attrs[f"chance_{n}"] for n in NETWORKS}
    for n, pid in zip(NETWORKS, ("overlap_teacher_offdiag_mean", "overlap_student_offdiag_mean")):
        out.append(Number(f"fig5_overlap_{n}_offdiag", NAME,
                          f"{n} principal-subspace overlap, off-diagonal mean (m = {c.m(n)})",
                          ov[n], "mean cos^2", paper_id=pid,
                          note=f"{conds}; state {STATE_NAMES[c.teacher_state if n == 'teacher' else c.student_state]}"))
    for n, pid in zip(NETWORKS, ("overlap_chance_m12", "overlap_chance_m25")):
        out.append(Number(f"fig5_overlap_chance_m{c.m(n)}", NAME,
                          f"chance overlap of random {c.m(n)}-dim subspaces of R^{c.n_units}",
                          chance[n], "mean cos^2", paper_id=pid if c.m(n) in (12, 25) else None,
                          note=f"{c.chance_samples} QR pairs; analytic m/N = {c.m(n) / c.n_units:.4f}"))
    ratio = ov["student"] / chance["student"]
    out.append(Number("fig5_overlap_student_over_chance", NAME,
                      "student overlap off-diagonal mean / chance (paper: under 2x)", ratio, "x chance"))
    out.append(Number("fig5_overlap_teacher_over_chance", NAME,
                      "teacher overlap off-diagonal mean / chance", ov["teacher"] / chance["teacher"],
                      "x chance"))
    solvers = (("", "dsa", "exact solver (cabra)"), ("_dsa_metric", "dsa_metric", "dsa-metric 2.0.2"))
    dsa_mean = {}
    for suffix, var, label in solvers:
        for n, pid in zip(NETWORKS, ("dsa_teacher_offdiag_mean", "dsa_student_offdiag_mean")):
            M = mt[f"{var}_{n}"]
            v = offdiag_mean(M)
            dsa_mean[var, n] = v
            if np.isnan(v):
                continue
            out.append(Number(f"fig5_dsa_{n}_offdiag{suffix}", NAME,
                              f"{n} DSA between tasks, off-diagonal mean, {label}", v, "euclidean",
                              paper_id=pid if not suffix else None,
                              note=f"{conds}; m={c.m(n)}, n_delays={c.n_delays}, rank={c.rank}"))
        M = mt[f"{var}_student"]
        if np.isnan(offdiag_mean(M)):
            continue
        for a, b, pid in SAME_SENSE + OPPOSITE_SENSE:
            out.append(Number(f"fig5_{pid}{suffix}", NAME,
                              f"student DSA, {SHORT[a]} vs {SHORT[b]}, {label}", pair_value(M, a, b),
                              "euclidean", paper_id=pid if not suffix else None))
    # the rotational-sense statement, beside the paper's pairs' values
    pn = {e["id"]: e["value"] for e in load_paper_numbers()}
    p_same = float(np.mean([pn[i] for _, _, i in SAME_SENSE]))
    p_opp = float(np.mean([pn[i] for _, _, i in OPPOSITE_SENSE]))
    sc = sense_contrast(mt["dsa_student"])
    spread = float(data.boot["difference"].std(dims.BOOTSTRAP, ddof=1))
    boot_q = data.boot["difference"].quantile([0.05, 0.95], dims.BOOTSTRAP).values
    out += [
        Number("fig5_sense_same_mean", NAME, "student DSA, mean of the same-sense pairs "
               "(CW-F8Inv, CCW-Reach)", sc["same"], "euclidean", note=f"paper: {p_same:.3f}"),
        Number("fig5_sense_opposite_mean", NAME, "student DSA, mean of the opposite-sense pairs "
               "(CW-CCW, CCW-F8Inv)", sc["opposite"], "euclidean", note=f"paper: {p_opp:.3f}"),
        Number("fig5_sense_difference", NAME, "student DSA, opposite-sense minus same-sense mean",
               sc["difference"], "euclidean", note=f"paper: {p_opp - p_same:.3f}"),
        Number("fig5_sense_difference_boot_sd", NAME,
               "bootstrap SD (over trials) of that difference", spread, "euclidean",
               note=f"{c.n_boot} resamples of each task's {c.trials_per_task} trials; 5-95% "
                    f"{boot_q[0]:.4f} to {boot_q[1]:.4f}"),
        Number("fig5_sense_difference_over_sd", NAME, "that difference / its bootstrap SD",
               sc["difference"] / spread if spread > 0 else float("inf"), "SD"),
    ]
    if not np.isnan(offdiag_mean(mt["dsa_metric_student"])):
        scm = sense_contrast(mt["dsa_metric_student"])
        out.append(Number("fig5_sense_difference_dsa_metric", NAME,
                          "student DSA, opposite- minus same-sense mean, dsa-metric", scm["difference"],
                          "euclidean"))
    # §4.3 claims
    offd = lambda M: np.asarray(M)[~np.eye(M.shape[0], dtype=bool)]  # noqa: E731
    t_ov_min = float(offd(mt["overlap_teacher"]).min())
    out.append(_claim("fig5_claim_teacher_overlap_high", "teacher overlap uniformly high (0.69)",
                      t_ov_min > 0.5, f"criterion: every off-diagonal teacher overlap > 0.5; min "
                      f"{t_ov_min:.3f}, mean {ov['teacher']:.3f}"))
    out.append(_claim("fig5_claim_student_overlap_under_2x_chance",
                      "student overlap less than 2x its random baseline", ratio < 2,
                      f"off-diagonal mean {ov['student']:.4f} = {ratio:.2f} x chance {chance['student']:.4f}"))
    s_ov_max = float(offd(mt["overlap_student"]).max())
    out.append(_claim("fig5_claim_student_overlap_below_teacher",
                      "student subspaces separated, the teacher's shared (every student pair below "
                      "every teacher pair)", s_ov_max < t_ov_min,
                      f"student max {s_ov_max:.3f} vs teacher min {t_ov_min:.3f}"))
    for var, label in (("dsa", "exact"), ("dsa_metric", "dsa-metric")):
        t, s = dsa_mean[var, "teacher"], dsa_mean[var, "student"]
        if np.isnan(t) or np.isnan(s):
            continue
        sfx = "" if var == "dsa" else "_dsa_metric"
        t_max = float(offd(mt[f"{var}_teacher"]).max())
        out.append(_claim(f"fig5_claim_teacher_dsa_uniformly_low{sfx}",
                          f"teacher DSA uniformly low ({label})", t_max < s,
                          f"criterion: every teacher pair below the student's mean; teacher max "
                          f"{t_max:.4f}, student mean {s:.4f}"))
        out.append(_claim(f"fig5_claim_student_dsa_higher{sfx}",
                          f"student DSA materially higher than the teacher's ({label})", s > 1.5 * t,
                          f"criterion: student mean > 1.5 x teacher mean (paper 0.25/0.12 = 2.1); "
                          f"ours {s:.4f}/{t:.4f} = {s / t:.2f}"))
        scv = sense_contrast(mt[f"{var}_student"])
        out.append(_claim(f"fig5_claim_sense_pairs_ordered{sfx}",
                          f"each same-sense pair below each opposite-sense pair ({label})",
                          scv["max_same"] < scv["min_opposite"],
                          f"same max {scv['max_same']:.4f}, opposite min {scv['min_opposite']:.4f}"))
    out.append(_claim("fig5_claim_rotational_sense",
                      "student DSA organised by rotational sense: same-sense mean below opposite-sense "
                      "mean by more than 2 bootstrap SD", sc["difference"] > 2 * spread,
                      f"difference {sc['difference']:.4f}, bootstrap SD {spread:.4f} "
                      f"({c.n_boot} resamples)"))
    return out
