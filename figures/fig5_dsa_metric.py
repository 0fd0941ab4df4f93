r"""dsa-metric's DSA matrices of Figure 5: computed once, shipped, refused when their inputs change.

dsa-metric 2.0.2's own ``DSA`` class (``backend="dsa-metric"`` of
:func:`cabra_analysis.dsa.compare`) on exactly Figure 5's reduced data takes minutes and ~3.5 GB,
so its two matrices ship in ``data/dsa_metric/fig5_dsa_metric.nc`` and Figure 5 draws them beside
our exact solver's.

Contract
--------
:func:`write_dsa_metric`
    Runs the backend on Figure 5's selected states (:func:`figures.fig5_analysis.select_states`)
    and writes ``teacher`` and ``student`` (task, task_other) with, in attrs, the inputs' hash
    (:func:`figures.fig5_analysis.inputs_key`: both weight hashes, the conditions, the DSA
    parameters), each network's state fingerprint, the package version, the command, the wall time
    and the backend.
:func:`load_dsa_metric`
    Reads the file back for the rollouts at hand, or raises :class:`~figures.paths.MissingInput`
    (no file) or :class:`~figures.rollout_cache.StaleInput` (its hash is not these inputs', or a
    fingerprint differs by more than :data:`FINGERPRINT_RTOL`), naming :data:`DSA_METRIC_COMMAND`.

Command
-------
``OMP_NUM_THREADS=1 python -m figures.fig5_dsa_metric`` reruns dsa-metric on Figure 5's (cached)
rollouts and writes the shipped file (minutes, ~3.5 GB).

Examples
--------
>>> DSA_METRIC_FILE.relative_to(DATA_DIR).as_posix()
'dsa_metric/fig5_dsa_metric.nc'
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import xarray as xr

from cabra_analysis import dims
from cabra_analysis.files import checksum_file, checksum_matches, write_with_checksum
from figures.fig5_analysis import Fig5Config, dsa_matrix, inputs_key, offdiag_mean, rollouts, select_states
from figures.paths import CACHE_DIR, DATA_DIR, require
from figures.rollout_cache import NETWORKS, StaleInput, fingerprint, inputs_hash

__all__ = ["DSA_METRIC_COMMAND", "DSA_METRIC_FILE", "FINGERPRINT_RTOL", "load_dsa_metric", "main",
           "recompute_dsa_metric", "write_dsa_metric"]

log = logging.getLogger(__name__)
DSA_METRIC_FILE = DATA_DIR / "dsa_metric" / "fig5_dsa_metric.nc"
DSA_METRIC_COMMAND = "OMP_NUM_THREADS=1 python -m figures.fig5_dsa_metric"
FINGERPRINT_RTOL = 1e-4  # the shipped models' rollouts differ by ~1e-7 between CPUs


def write_dsa_metric(path: Path, teacher: xr.Dataset, student: xr.Dataset,
                     config: Fig5Config = Fig5Config(), backend: str = "dsa-metric",
                     progress: bool = True) -> xr.Dataset:
    """Run ``backend`` (dsa-metric) on Figure 5's reduced data and write the labelled result.

    The file holds ``teacher`` and ``student`` (task, task_other) matrices and, in attrs, the
    inputs' hash (:func:`~figures.fig5_analysis.inputs_key`: both weight hashes, conditions, DSA
    parameters), each network's state fingerprint, the package version, the command, the wall time
    and the backend (``"cabra"`` only in examples and tests, where dsa-metric would take too long).

    Examples
    --------
    >>> import tempfile
    >>> from figures.fig5_analysis import SMALL, rollouts
    >>> teacher, student = rollouts(SMALL)
    >>> path = Path(tempfile.mkdtemp()) / "dm.nc"
    >>> res = write_dsa_metric(path, teacher, student, SMALL, backend="cabra", progress=False)
    >>> res["student"].dims, load_dsa_metric(path, teacher, student, SMALL).attrs["backend"]
    (('task', 'task_other'), 'cabra')
    """
    key = inputs_key(teacher, student, config)
    out, attrs = {}, {}
    t0 = time.perf_counter()
    for ds, network in zip((teacher, student), NETWORKS):
        states = select_states(ds, network, config)
        t1 = time.perf_counter()
        M = dsa_matrix(states, config.m(network), config, backend=backend, progress=progress)
        log.info("fig5: %s DSA (%s) in %.1f s", network, backend, time.perf_counter() - t1)
        attrs[f"seconds_{network}"] = time.perf_counter() - t1
        attrs[f"fingerprint_{network}"] = json.dumps(fingerprint(states).tolist())
        if "dsa_metric_version" in M.attrs:
            attrs["dsa_metric_version"] = M.attrs["dsa_metric_version"]
        attrs["seed"] = M.attrs.get("seed", -1)
        out[network] = M.copy()
        out[network].attrs = {}
    res = xr.Dataset(out, attrs=dict(
        attrs, backend=backend, inputs_hash=inputs_hash(key), inputs=json.dumps(key, sort_keys=True),
        command=DSA_METRIC_COMMAND, seconds=time.perf_counter() - t0,
        created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        description="DSA (euclidean) between the five compound tasks of Figure 5, computed by "
                    "dsa-metric's DSA class on the same PCA-reduced movement-epoch states as our "
                    "exact solver; off-diagonal entries symmetric, diagonal 0"))
    write_with_checksum(Path(path), lambda tmp: res.to_netcdf(tmp, engine="h5netcdf", mode="w"))
    return res


def load_dsa_metric(path: Path, teacher: xr.Dataset, student: xr.Dataset,
                    config: Fig5Config = Fig5Config()) -> xr.Dataset:
    """The shipped dsa-metric matrices, refused unless computed from these inputs.

    Raises
    ------
    figures.paths.MissingInput
        No file at ``path`` (naming :data:`DSA_METRIC_COMMAND`).
    figures.rollout_cache.StaleInput
        Its inputs' hash (weights, conditions, DSA parameters) is not these inputs', or a
        network's state fingerprint differs by more than ``FINGERPRINT_RTOL`` (other rollouts).

    Examples
    --------
    >>> import tempfile
    >>> from dataclasses import replace
    >>> from figures.fig5_analysis import SMALL, rollouts
    >>> teacher, student = rollouts(SMALL)
    >>> path = Path(tempfile.mkdtemp()) / "dm.nc"
    >>> _ = write_dsa_metric(path, teacher, student, SMALL, backend="cabra", progress=False)
    >>> try:
    ...     load_dsa_metric(path, teacher, student, replace(SMALL, rank=6))
    ... except StaleInput as err:
    ...     print(str(err).split("; ")[1])
    they differ in rank)
    """
    require(path, DSA_METRIC_COMMAND)
    if checksum_matches(path) is False:
        raise StaleInput(f"{path} does not match its checksum ({checksum_file(path).name}): the file is damaged "
                         f"or was changed by hand; restore it, or recompute it with: {DSA_METRIC_COMMAND}")
    res = xr.load_dataset(path, engine="h5netcdf")
    key = inputs_key(teacher, student, config)
    want = inputs_hash(key)
    got = res.attrs.get("inputs_hash", "missing")
    if got != want:
        theirs = json.loads(res.attrs.get("inputs", "{}"))
        diff = sorted(k for k in set(key) | set(theirs) if key.get(k) != theirs.get(k))
        raise StaleInput(path, DSA_METRIC_COMMAND,
                         f"its inputs hash is {got[:12]}, these rollouts' {want[:12]}; they differ "
                         f"in {', '.join(diff) or 'the hash only'}")
    for ds, network in zip((teacher, student), NETWORKS):
        ours = fingerprint(select_states(ds, network, config))
        theirs = np.asarray(json.loads(res.attrs.get(f"fingerprint_{network}", "[]")))
        if theirs.shape != ours.shape or not np.allclose(theirs, ours, rtol=FINGERPRINT_RTOL,
                                                         atol=1e-9):
            raise StaleInput(path, DSA_METRIC_COMMAND,
                             f"the same weights and conditions, but the {network}'s states differ "
                             f"from those it was computed from (fingerprint beyond "
                             f"{FINGERPRINT_RTOL:g} relative)")
    if list(res["teacher"][dims.TASK].values) != list(config.tasks):
        raise StaleInput(path, DSA_METRIC_COMMAND, "its tasks are not these")
    return res


def recompute_dsa_metric(config: Fig5Config = Fig5Config(), path: Path = DSA_METRIC_FILE,
                         cache_dir: Path | None = CACHE_DIR) -> xr.Dataset:
    """dsa-metric on Figure 5's (cached) rollouts, written to ``path`` (what the command runs)."""
    teacher, student = rollouts(config, cache_dir)
    return write_dsa_metric(path, teacher, student, config)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m figures.fig5_dsa_metric``: recompute the shipped dsa-metric matrices."""
    p = argparse.ArgumentParser(prog="python -m figures.fig5_dsa_metric",
                                description=f"Run dsa-metric on Figure 5's rollouts (minutes, ~3.5 GB) and "
                                            f"write {DSA_METRIC_FILE.name}.")
    p.add_argument("--cache", type=Path, default=CACHE_DIR, help="cache folder (rollouts)")
    p.add_argument("--out", type=Path, default=DSA_METRIC_FILE, help="the file to write")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    logging.getLogger("figures").setLevel(logging.INFO)
    res = recompute_dsa_metric(Fig5Config(), args.out, args.cache)
    sys.stdout.write(f"wrote {args.out} in {res.attrs['seconds']:.0f} s: teacher "
                     f"{offdiag_mean(res['teacher']):.4f}, student {offdiag_mean(res['student']):.4f}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
