"""Sweeps: many independent jobs, each a plain function of (config, seed), on dask.distributed.

The engine is dask.distributed: here a :class:`~distributed.LocalCluster` of single-threaded
worker processes (two on a 2-core machine), and beyond one machine any dask scheduler (e.g.
dask-jobqueue's ``SLURMCluster``) through ``client=``. This module is the only one that knows
the engine; a job runs just as well without it (:func:`run_job`).

Sweep folder (``root``)::

    <name>-<config hash>-seed<seed>/
        job.json       the job: its function, config and seed
        ...            whatever the job writes while it runs (checkpoints: a re-run resumes from them)
        result.json    written atomically when the job finishes; a re-run skips the job

A job function has the signature ``fn(config: dict, seed: int, folder: Path) -> dict`` (JSON-able
result); it must be importable by name (``"package.module:function"``), so workers on other
machines can run it.

Example
-------
>>> import tempfile
>>> jobs = [Job("demo", "cabra_models.training.sweep:demo_job", {"scale": s}, seed) for s in (1, 2) for seed in (0, 1)]
>>> report = run_sweep(jobs, tempfile.mkdtemp(), engine=None, progress=False)  # in this process
>>> report.failed, len(report.finished)
({}, 4)
>>> ds = gather(report.root)
>>> ds["value"].sizes
Frozen({'config': 2, 'seed': 2})
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import logging
import signal
import subprocess
import sys
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from cabra_models.persistence.checkpoint import atomic_write_json
from cabra_models.persistence.run_lock import run_lock

__all__ = ["WORKER_CONFIG", "Job", "SweepReport", "config_hash", "demo_job", "gather", "run_job", "run_sweep"]

log = logging.getLogger(__name__)

#: dask settings for the local cluster's workers. dask's nanny starts each worker with
#: ``MALLOC_TRIM_THRESHOLD_=65536``, which makes glibc hand freed memory back to the system at
#: every chance; a training allocates and frees its activations every iteration, so it pays for
#: that again and again (two student jobs side by side: 2.68 s per iteration as plain processes,
#: 3.24 s as plain processes with that variable set, 3.71-3.75 s as dask workers). We keep dask's
#: one-thread BLAS settings and leave malloc alone. The statistical profiler (100 samples a second,
#: each taking the GIL) is off too: our jobs are long and single-threaded, with nothing to profile.
#: ``python -m cabra_models.bench sweep`` measures the engines side by side.
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.nanny.pre-spawn-environ": {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1,
                                            "OPENBLAS_NUM_THREADS": 1},
}


def config_hash(config: dict) -> str:
    """SHA-256 of a JSON-able config in canonical form (sorted keys), first 12 hex digits.

    >>> config_hash({"a": 1, "b": [2, 3]}) == config_hash({"b": [2, 3], "a": 1})
    True
    """
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:12]


@dataclass(frozen=True)
class Job:
    """One unit of a sweep: ``fn(config, seed, folder)``, named for reports.

    Parameters
    ----------
    name : str
        A short label (no slashes), e.g. ``"student"``.
    fn : str
        The job function as ``"module:function"``.
    config : dict
        JSON-able; with ``seed`` it keys the job's folder.
    seed : int
    """

    name: str
    fn: str
    config: dict = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self):
        if "/" in self.name or not self.name:
            raise ValueError(f"a job name is a short label without slashes, got {self.name!r}")
        if ":" not in self.fn:
            raise ValueError(f"fn is 'module:function', got {self.fn!r}")
        json.dumps(self.config)  # must be JSON-able: raises TypeError naming the value otherwise

    @property
    def key(self) -> str:
        return f"{self.name}-{config_hash(self.config)}-seed{self.seed}"

    def function(self) -> Callable[[dict, int, Path], dict]:
        module, _, name = self.fn.partition(":")
        return getattr(importlib.import_module(module), name)


def run_job(job: Job, root: str | Path) -> dict:
    """Run ``job`` in ``root/<job.key>`` unless its ``result.json`` exists; returns the result.

    Without any engine: this is what each worker calls. An interrupted job is run again from
    the start of its function, which resumes from whatever checkpoints it wrote in its folder.
    The job folder is locked while the job runs: a second sweep on the same root waits for the
    job the first is running, then finds it done, so every job runs once.
    """
    folder = Path(root) / job.key
    done = folder / "result.json"
    if done.is_file():
        return json.loads(done.read_text())["result"]
    with run_lock(folder, f"sweep job {job.key}", wait=True):
        if done.is_file():  # finished by another sweep while this one waited
            return json.loads(done.read_text())["result"]
        atomic_write_json(folder / "job.json", dataclasses.asdict(job))
        result = job.function()(dict(job.config), job.seed, folder)
        atomic_write_json(done, {"job": dataclasses.asdict(job), "result": result})
    return result


def _run_reporting(job: Job, root: str) -> tuple[str, Any]:
    """A job in this process: ("ok", result) or ("failed", the traceback), so one failure stops nothing."""
    try:
        return "ok", run_job(job, root)
    except Exception:  # reported by name to the caller, with its traceback
        return "failed", traceback.format_exc()


def _run_isolated(job: Job, root: str) -> tuple[str, Any]:
    """A worker's call: the job in a child process of its own, so a job whose process dies (killed,
    a segfault, out of memory) is reported as failed with its exit status while the worker and the
    other jobs go on. The child's output goes to ``<job folder>/job.log``."""
    folder = Path(root) / job.key
    folder.mkdir(parents=True, exist_ok=True)
    code = "import sys; from cabra_models.training.sweep import _child; _child(sys.argv[1], sys.argv[2])"
    with open(folder / "job.log", "ab") as out:
        proc = subprocess.run([sys.executable, "-c", code, json.dumps(dataclasses.asdict(job)), str(root)],
                              stdout=out, stderr=subprocess.STDOUT)
    tail = (folder / "job.log").read_text(errors="replace")[-4000:]
    if proc.returncode == 0 and (folder / "result.json").is_file():
        return "ok", json.loads((folder / "result.json").read_text())["result"]
    if proc.returncode < 0:
        how = f"its process was killed by {signal.Signals(-proc.returncode).name}"
    else:
        how = f"its process exited with status {proc.returncode}"
    return "failed", f"{tail}\njob {job.key}: {how} (log: {folder / 'job.log'})"


def _child(job_json: str, root: str) -> None:
    """Entry point of :func:`_run_isolated`'s child process: run the job; a failure exits non-zero."""
    run_job(Job(**json.loads(job_json)), root)


@dataclass
class SweepReport:
    """What a sweep did: results of the jobs that finished, tracebacks of those that failed."""

    root: Path
    finished: dict[str, dict] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)

    def summary(self) -> str:
        lines = [f"{len(self.finished)} finished, {len(self.failed)} failed in {self.root}"]
        for key, tb in self.failed.items():
            lines.append(f"  FAILED {key}: {tb.strip().splitlines()[-1]}")
        return "\n".join(lines)


def run_sweep(jobs: Sequence[Job], root: str | Path, *, engine: str | None = "local", client=None,
              n_workers: int = 2, progress: bool = True) -> SweepReport:
    """Run every job (finished ones are skipped), each once, and report.

    Parameters
    ----------
    jobs : sequence of Job
        Keys must be distinct.
    root : path
        The sweep folder.
    engine : "local" or None
        ``"local"``: a dask LocalCluster of ``n_workers`` single-threaded processes; ``None``: one
        after another in this process (no dask). Ignored when ``client`` is given.
    client : distributed.Client, optional
        An existing cluster's client (any scheduler).
    """
    from tqdm.auto import tqdm

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"jobs must differ in name, config or seed; repeated: "
                         f"{sorted({k for k in keys if keys.count(k) > 1})}")
    report = SweepReport(root)
    bar = tqdm(total=len(jobs), desc="sweep", disable=not progress, dynamic_ncols=True)

    def record(job: Job, outcome: tuple[str, Any]) -> None:
        status, value = outcome
        if status == "ok":
            report.finished[job.key] = value
        else:
            report.failed[job.key] = value
            log.error("job %s failed:\n%s", job.key, value)
        bar.update()

    if client is None and engine is None:
        for job in jobs:
            record(job, _run_reporting(job, str(root)))
    elif client is not None:
        _run_on(client, jobs, root, record)
    elif engine == "local":
        _require_dask()
        import dask
        from distributed import Client, LocalCluster

        with dask.config.set(WORKER_CONFIG), \
                LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
                             silence_logs=logging.ERROR) as cluster, Client(cluster) as local:
            _run_on(local, jobs, root, record)
    else:
        raise ValueError(f'engine must be "local" or None, got {engine!r}')
    bar.close()
    return report


def _require_dask() -> None:
    """dask is the sweeps' optional extra: say how to install it rather than fail on an import."""
    try:
        importlib.import_module("distributed")
    except ImportError as err:
        raise ImportError('engine="local" runs on dask.distributed, which is not installed: '
                          'pip install "cabra[sweeps]" (or run with engine=None, one job after another)') from err


def _run_on(client, jobs: Sequence[Job], root: Path, record) -> None:
    from distributed import as_completed

    futures = {client.submit(_run_isolated, job, str(root), key=f"cabra-{job.key}", pure=False): job
               for job in jobs}
    for future in as_completed(futures):
        record(futures[future], future.result())


def gather(root: str | Path, scalars: Iterable[str] | None = None):
    """The finished jobs' scalar results as one Dataset with dims (config, seed).

    Jobs sharing a name and config form one ``config`` entry (labelled by name and hash, with the
    config as JSON in the ``config_json`` coordinate); numbers missing for a seed are NaN. The
    order is sorted by key, so gathering the same folder twice gives the same dataset.
    """
    import numpy as np
    import xarray as xr

    rows = []
    for done in sorted(Path(root).glob("*/result.json")):
        payload = json.loads(done.read_text())
        rows.append((payload["job"], payload["result"]))
    if not rows:
        raise FileNotFoundError(f"no finished jobs (result.json) under {root}")
    configs = sorted({(j["name"], config_hash(j["config"])) for j, _ in rows})
    seeds = sorted({j["seed"] for j, _ in rows})
    config_json = {(j["name"], config_hash(j["config"])): json.dumps(j["config"], sort_keys=True) for j, _ in rows}
    names = sorted(set(scalars) if scalars is not None else
                   {k for _, r in rows for k, v in r.items() if isinstance(v, (int, float)) and not isinstance(v, bool)})
    data = {n: np.full((len(configs), len(seeds)), np.nan) for n in names}
    for job, result in rows:
        i, s = configs.index((job["name"], config_hash(job["config"]))), seeds.index(job["seed"])
        for n in names:
            if n in result:
                data[n][i, s] = float(result[n])
    return xr.Dataset({n: (("config", "seed"), v) for n, v in data.items()},
                      coords={"config": [f"{n}-{h}" for n, h in configs], "seed": seeds,
                              "config_json": ("config", [config_json[c] for c in configs])},
                      attrs={"root": str(root), "n_jobs": len(rows)})


# ---------------------------------------------------------------------- jobs
def demo_job(config: dict, seed: int, folder: Path) -> dict:
    """A toy job for tests and examples: ``value = scale * (seed + 1)``.

    With ``steps`` it counts that many steps, ``sleep`` seconds each, checkpointing its progress
    in ``folder/progress.json`` after every step, so an interrupted run resumes where it stopped
    (``resumed_from`` in the result); ``fail`` raises, to show how failures are reported, and ``kill``
    kills the job's own process.
    """
    import time

    if config.get("fail"):
        raise RuntimeError(f"demo job asked to fail (seed {seed})")
    if config.get("kill"):  # dies as a segfault or the out-of-memory killer would end it: no exception
        import os
        import signal

        os.kill(os.getpid(), signal.SIGKILL)
    progress = folder / "progress.json"
    start = json.loads(progress.read_text())["done"] if progress.is_file() else 0
    for step in range(start, int(config.get("steps", 0))):
        time.sleep(float(config.get("sleep", 0.0)))
        atomic_write_json(progress, {"done": step + 1})
    return {"value": float(config["scale"]) * (seed + 1), "resumed_from": start}


