"""Speed benchmark: our DSA against dsa-metric on the same data, plus rank and overlap timings.

Run ``python -m cabra_analysis.bench`` for the paper's protocol (5 tasks, each
128 trials x 200 steps x 25 dims, ``n_delays=90``, ``rank=150``, euclidean, full 5x5
matrix, 2 threads; dsa-metric's side takes minutes and ~3.5 GB) or with ``--quick`` for
small sizes. Each backend runs in its own subprocess with the thread count fixed
before numpy/torch load, so the peak resident memory (``ru_maxrss``) is per backend.
The report prints both times, their ratio, both peaks, the largest difference of
distances, and a rotated-observation check (task 0 against a copy with ``Y = X Q^T``,
``det Q = -1``), whose true distance is ~0.

Example
-------
>>> from cabra_analysis import bench
>>> cfg = bench.config(quick=True)
>>> cfg["n_delays"], cfg["rank"]
(10, 30)
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Iterator

from .files import atomic_write_text

__all__ = ["config", "make_data", "run_backend", "main"]

log = logging.getLogger("cabra_analysis.bench")

PAPER = dict(n_tasks=5, n_conditions=32, n_repeats=4, n_time=200, n_units=25, n_latent=8,
             n_delays=90, rank=150, score_method="euclidean", hidden_units=256, m_overlap=25)
QUICK = dict(n_tasks=3, n_conditions=8, n_repeats=2, n_time=60, n_units=10, n_latent=4,
             n_delays=10, rank=30, score_method="euclidean", hidden_units=64, m_overlap=8)


def config(quick: bool = False) -> dict:
    """Sizes of the benchmark.

    Parameters
    ----------
    quick : bool, default False
        Small sizes for iterating instead of the paper's protocol.

    Returns
    -------
    dict

    Example
    -------
    >>> config()["rank"]
    150
    """
    return dict(QUICK if quick else PAPER)


def make_data(cfg: dict, seed: int = 0, n_units: int | None = None):
    """Seeded synthetic task data: a list of (trials, time, units) arrays, one per task.

    Parameters
    ----------
    cfg : dict
        From :func:`config`.
    seed : int, default 0
    n_units : int or None
        Override ``cfg["n_units"]``.

    Returns
    -------
    list of numpy.ndarray

    Example
    -------
    >>> xs = make_data(config(quick=True))
    >>> len(xs), xs[0].shape
    (3, (16, 60, 10))
    """
    from .rollouts import synthetic_rollouts

    ds = synthetic_rollouts(
        n_tasks=cfg["n_tasks"], n_conditions=cfg["n_conditions"], n_repeats=cfg["n_repeats"],
        n_time=cfg["n_time"], n_units=n_units or cfg["n_units"], n_latent=cfg["n_latent"],
        seed=seed,
    )
    h = ds["hidden"].stack(trial=("condition", "repeat")).transpose("task", "trial", "time", "unit")
    return [h.isel(task=k).values.copy() for k in range(cfg["n_tasks"])]


def _rotated(x, seed: int):
    import numpy as np

    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((x.shape[-1], x.shape[-1])))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) > 0:
        q[:, 0] = -q[:, 0]
    return x @ q.T


@contextmanager
def _torch_threads(threads: int) -> Iterator[None]:
    """torch's intra-op thread count set to ``threads`` inside the block, restored after it."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _child(backend: str, quick: bool, seed: int, threads: int, out: str) -> None:
    """Body of one backend's subprocess: writes a JSON report to ``out``.

    For dsa-metric, torch runs on ``threads`` threads while the backend runs (the caller's
    count is restored afterwards, should this be called in-process).
    """
    with _torch_threads(threads) if backend == "dsa-metric" else nullcontext():
        _child_report(backend, quick, seed, out)


def _child_report(backend: str, quick: bool, seed: int, out: str) -> None:
    import resource

    import numpy as np

    from . import dsa

    cfg = config(quick)
    xs = make_data(cfg, seed)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kw = dict(n_delays=cfg["n_delays"], rank=cfg["rank"], score_method=cfg["score_method"],
              backend=backend, progress=True, seed=seed)
    compile_seconds = 0.0
    if backend == "cabra":  # numba compiles the alignment loop on first use in an environment (cached
        # on disk after that): load or compile it here, outside the timing, and report it
        tw = time.perf_counter()
        rng = np.random.default_rng(seed)
        dsa.operator_distance(rng.standard_normal((90, 90)), rng.standard_normal((90, 90)), max_iter=2)
        compile_seconds = time.perf_counter() - tw
    t0 = time.perf_counter()
    D = dsa.compare(xs, **kw)
    elapsed = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t1 = time.perf_counter()
    rot = float(dsa.compare(xs[0], _rotated(xs[0], seed + 1), **kw))
    rot_time = time.perf_counter() - t1
    atomic_write_text(out, json.dumps(dict(
        backend=backend, seconds=elapsed, compile_seconds=compile_seconds, matrix=np.asarray(D.values).tolist(),
        maxrss_mb_before=rss0 / 1024, maxrss_mb=rss1 / 1024, rotated=rot, rotated_seconds=rot_time,
    )))


def run_backend(backend: str, quick: bool = False, seed: int = 0, threads: int = 2) -> dict:
    """Run one backend in a fresh subprocess with ``threads`` BLAS/torch threads.

    Parameters
    ----------
    backend : {"cabra", "dsa-metric"}
    quick : bool, default False
    seed : int, default 0
    threads : int, default 2

    Returns
    -------
    dict
        ``backend``, ``seconds``, ``compile_seconds`` (loading or compiling the alignment loop
        before the timing; 0 for dsa-metric), ``matrix``, ``maxrss_mb`` (peak resident memory of
        the process), ``maxrss_mb_before`` (after imports and data), ``rotated`` (the
        rotated-observation check) and ``rotated_seconds``.

    Example
    -------
    Ours at the quick sizes takes a few seconds (dsa-metric's side, minutes):

    >>> r = run_backend("cabra", quick=True, threads=1)
    >>> sorted(r)  # doctest: +NORMALIZE_WHITESPACE
    ['backend', 'compile_seconds', 'matrix', 'maxrss_mb', 'maxrss_mb_before', 'rotated',
     'rotated_seconds', 'seconds']
    >>> len(r["matrix"]), r["rotated"] < 1e-6
    (3, True)
    """
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(threads)
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "report.json")
        code = (f"from cabra_analysis.bench import _child; "
                f"_child({backend!r}, {quick!r}, {seed!r}, {threads!r}, {out!r})")
        subprocess.run([sys.executable, "-c", code], env=env, check=True,
                       cwd=str(Path(__file__).resolve().parent.parent))
        return json.loads(Path(out).read_text())


def _time_rank_overlap(cfg: dict, seed: int) -> dict:
    import numpy as np
    import xarray as xr

    from .rank import effective_rank
    from .subspace import subspace_overlap

    xs = make_data(cfg, seed, n_units=cfg["hidden_units"])
    da = xr.DataArray(np.stack(xs), dims=("task", "trial", "time", "unit"))
    t0 = time.perf_counter()
    er = effective_rank(da, trial_dims=("trial",), n_boot=10, seed=seed)
    t1 = time.perf_counter()
    ov = subspace_overlap(da, m=cfg["m_overlap"], sample_dims=("trial", "time"))
    t2 = time.perf_counter()
    return dict(rank_seconds=t1 - t0, overlap_seconds=t2 - t1,
                rank_mean=er["mean"].values.tolist(), overlap_offdiag_mean=float(
                    (ov.sum() - np.trace(ov.values)) / (ov.size - ov.shape[0])))


def main(argv: list[str] | None = None) -> dict:
    """Command line: ``python -m cabra_analysis.bench [--quick] [--threads 2] [--seed 0]``.

    dsa-metric's side takes minutes: ``--save-dsa-metric PATH`` keeps its report, and
    ``--dsa-metric-from PATH`` compares a later run of ours with it without rerunning it.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    dict
        Everything that was printed, as numbers.

    Example
    -------
    Ours only, at the quick sizes (a few seconds; it logs the report):

    >>> summary = main(["--quick", "--skip-dsa-metric"])
    >>> sorted(summary)
    ['cabra', 'overlap_offdiag_mean', 'overlap_seconds', 'rank_mean', 'rank_seconds']
    >>> summary["cabra"]["rotated"] < 1e-6
    True
    """
    import numpy as np

    parser = argparse.ArgumentParser(prog="python -m cabra_analysis.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes instead of the paper's")
    parser.add_argument("--threads", type=int, default=None,
                        help="BLAS/torch threads per backend (default: 2, or 1 with --quick)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-dsa-metric", action="store_true", help="time ours only")
    parser.add_argument("--save-dsa-metric", metavar="PATH", default=None,
                        help="write dsa-metric's report (times, distances) to PATH as JSON")
    parser.add_argument("--dsa-metric-from", metavar="PATH", default=None,
                        help="read dsa-metric's report from PATH (written by --save-dsa-metric "
                             "with the same sizes, seed and threads) instead of running it")
    args = parser.parse_args(argv)
    if args.dsa_metric_from and (args.skip_dsa_metric or args.save_dsa_metric):
        parser.error("--dsa-metric-from excludes --skip-dsa-metric and --save-dsa-metric")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = config(args.quick)
    if args.threads is None:
        args.threads = 1 if args.quick else 2
    log.info("DSA benchmark (%s): %d tasks x %d trials x %d steps x %d dims, n_delays=%d, "
             "rank=%d, %s, %d threads", "quick" if args.quick else "paper sizes", cfg["n_tasks"],
             cfg["n_conditions"] * cfg["n_repeats"], cfg["n_time"], cfg["n_units"],
             cfg["n_delays"], cfg["rank"], cfg["score_method"], args.threads)
    try:
        log.info("load average at start: %s", " ".join(f"{v:.2f}" for v in os.getloadavg()))
    except OSError:  # pragma: no cover
        pass
    results = {"cabra": run_backend("cabra", args.quick, args.seed, args.threads)}
    setup = dict(quick=args.quick, seed=args.seed, threads=args.threads)
    if args.dsa_metric_from:
        saved = json.loads(Path(args.dsa_metric_from).read_text())
        if saved.get("setup") != setup:
            raise SystemExit(f"{args.dsa_metric_from} was written for {saved.get('setup')}, "
                             f"this run is {setup}")
        results["dsa-metric"] = saved["report"]
        log.info("dsa-metric: read from %s (not run)", args.dsa_metric_from)
    elif not args.skip_dsa_metric:
        results["dsa-metric"] = run_backend("dsa-metric", args.quick, args.seed, args.threads)
        if args.save_dsa_metric:
            atomic_write_text(args.save_dsa_metric, json.dumps(
                dict(setup=setup, report=results["dsa-metric"])))
    for name, r in results.items():
        log.info("%-10s  %8.2f s   peak RSS %7.0f MB (%4.0f MB after imports and data)   "
                 "rotated copy: %.2e (%.1f s)", name, r["seconds"], r["maxrss_mb"],
                 r["maxrss_mb_before"], r["rotated"], r["rotated_seconds"])
    if results["cabra"].get("compile_seconds", 0.0) > 1.0:
        log.info("cabra: %.1f s before the timing to compile the alignment loop (first use in this "
                 "environment; cached on disk for later runs)", results["cabra"]["compile_seconds"])
    summary = {name: {k: v for k, v in r.items() if k != "matrix"} for name, r in results.items()}
    if "dsa-metric" in results:
        ours = np.array(results["cabra"]["matrix"])
        theirs = np.array(results["dsa-metric"]["matrix"])
        diff = ours - theirs
        off = ~np.eye(len(ours), dtype=bool)
        summary.update(
            speedup=results["dsa-metric"]["seconds"] / results["cabra"]["seconds"],
            max_abs_difference=float(np.abs(diff[off]).max()),
            max_ours_above=float(diff[off].max()), max_ours_below=float(-diff[off].min()),
        )
        log.info("speed-up: %.1fx   largest |ours - dsa-metric|: %.3e   ours above theirs by at "
                 "most %.3e, below by up to %.3e", summary["speedup"], summary["max_abs_difference"],
                 summary["max_ours_above"], summary["max_ours_below"])
        log.info("ours:\n%s\ndsa-metric:\n%s", np.array2string(ours, precision=5),
                 np.array2string(theirs, precision=5))
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=args.threads, user_api="blas"):
        extra = _time_rank_overlap(cfg, args.seed)
    summary.update(extra)
    log.info("effective rank (%d tasks, %d units, n_boot=10): %.2f s; subspace overlap (m=%d): "
             "%.2f s", cfg["n_tasks"], cfg["hidden_units"], extra["rank_seconds"], cfg["m_overlap"],
             extra["overlap_seconds"])
    try:
        log.info("load average at end: %s", " ".join(f"{v:.2f}" for v in os.getloadavg()))
    except OSError:  # pragma: no cover
        pass
    return summary


if __name__ == "__main__":
    main()
