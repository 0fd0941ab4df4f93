"""Sweeps on dask.distributed: finishing, resuming after a kill, reporting failures, gathering."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cabra_models.training.sweep import Job, gather, run_job, run_sweep

DEMO = "cabra_models.training.sweep:demo_job"


def test_four_jobs_finish_on_a_local_cluster_and_gather(tmp_path):
    jobs = [Job("demo", DEMO, {"scale": s}, seed) for s in (1.0, 3.0) for seed in (0, 1)]
    report = run_sweep(jobs, tmp_path, engine="local", n_workers=2, progress=False)
    assert report.failed == {} and sorted(report.finished) == sorted(j.key for j in jobs)
    ds = gather(tmp_path)
    assert ds["value"].sizes == {"config": 2, "seed": 2}
    by_scale = {json.loads(c)["scale"]: ds["value"].sel(config=k).values
                for k, c in zip(ds.config.values, ds.config_json.values)}
    np.testing.assert_array_equal(by_scale[3.0], [3.0, 6.0])
    again = gather(tmp_path)  # deterministic
    assert again.identical(ds)
    # a second run skips what finished: no job runs again (result files keep their times)
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.glob("*/result.json")}
    run_sweep(jobs, tmp_path, engine=None, progress=False)
    assert {p: p.stat().st_mtime_ns for p in tmp_path.glob("*/result.json")} == stamps


def test_a_failing_job_is_reported_by_name_and_the_others_finish(tmp_path):
    jobs = [Job("demo", DEMO, {"scale": 1.0}, 0), Job("bad", DEMO, {"scale": 1.0, "fail": True}, 0),
            Job("demo", DEMO, {"scale": 2.0}, 0)]
    report = run_sweep(jobs, tmp_path, engine="local", n_workers=2, progress=False)
    assert list(report.failed) == [jobs[1].key] and "asked to fail" in report.failed[jobs[1].key]
    assert len(report.finished) == 2 and "FAILED bad-" in report.summary()
    assert gather(tmp_path)["value"].sizes["config"] == 2


def test_a_killed_job_resumes_from_its_checkpoint(tmp_path):
    job = Job("count", DEMO, {"scale": 1.0, "steps": 40, "sleep": 0.05}, 0)
    code = (f"from cabra_models.training.sweep import Job, run_job; "
            f"run_job(Job('count', {DEMO!r}, {job.config!r}, 0), {str(tmp_path)!r})")
    proc = subprocess.Popen([sys.executable, "-c", code])
    progress = tmp_path / job.key / "progress.json"
    deadline = time.time() + 60
    while time.time() < deadline and not (progress.exists() and json.loads(progress.read_text())["done"] >= 5):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = json.loads(progress.read_text())["done"]
    assert 5 <= killed_at < 40 and not (tmp_path / job.key / "result.json").exists()
    result = run_job(job, tmp_path)
    assert result["resumed_from"] == killed_at and json.loads(progress.read_text())["done"] == 40


def test_jobs_are_checked_where_they_enter():
    with pytest.raises(ValueError, match="module:function"):
        Job("x", "no_colon", {})
    with pytest.raises(TypeError):
        Job("x", DEMO, {"bad": object()})
    with pytest.raises(ValueError, match="repeated"):
        run_sweep([Job("x", DEMO, {"scale": 1}), Job("x", DEMO, {"scale": 1})], "unused", engine=None)


def test_cli_sweep_refuses_unknown_recipes_and_prints_the_ablation_table(tmp_path, capsys):
    from cabra_models.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["-q", "sweep", "--recipes", "no-such-recipe", "--root", str(tmp_path)])
    assert exit_.value.code == 2 and "unknown recipe" in capsys.readouterr().err
    assert main(["-q", "ablations"]) == 0
    out = capsys.readouterr().out
    assert "shipped (headline)" in out and "0.0056" in out
    assert "stale" not in out  # every shipped transfer was made with the weights shipped now


def test_the_ablation_table_marks_transfers_of_other_weights_stale(monkeypatch, capsys):
    from cabra_models.cli import main

    monkeypatch.setattr("cabra_models.release.ablation_report.weights_hash", lambda model: "re-shipped")
    assert main(["-q", "ablations"]) == 0
    out = capsys.readouterr().out
    assert "0.0074" not in out and "stale: no-diayn's transfer runs" in out
    assert out.splitlines()[1].split()[-2:] == ["stale", "stale"]


def test_the_ablation_table_holds_the_shipped_evaluations_and_soft_transfers(tmp_path):
    """The report's numbers are the shipped ones: each student's config.json evaluation, and the seed
    mean of the soft policy's final hand L1 in the shipped transfer results (its student as the
    headline); a results file that is not there leaves its networks out."""
    from cabra_models.experiments.transfer import TRANSFER_FILE, load_transfer, summarise
    from cabra_models.persistence.zoo import STUDENT_DIR, ablation_names, shipped_info
    from cabra_models.release.ablation_report import HEADLINE, ablation_table

    table = ablation_table(ablations=tmp_path / "none.nc")
    assert list(table.evaluation) == [HEADLINE, *ablation_names()]
    assert table.evaluation[HEADLINE] == shipped_info(STUDENT_DIR)["evaluation"]
    shipped = summarise(load_transfer(TRANSFER_FILE))
    assert set(table.transfer) == {HEADLINE, "teacher"} and not table.stale
    for target in ("two_petal", "butterfly"):
        final = shipped[target, "soft"]["final"]
        assert table.transfer[HEADLINE][target] == final["student"][0]
        assert table.transfer["teacher"][target] == final["teacher"][0]


def test_the_ablation_report_marks_runs_stale_not_run_and_ablations_not_shipped():
    from cabra_models.plant.tasks import FULL_TASKS
    from cabra_models.release.ablation_report import AblationTable, format_ablation_table

    ev = {"tasks": {t: {"hand_l1": 0.01 * (k + 1)} for k, t in enumerate(FULL_TASKS)}, "mean": 0.03, "worst": 0.05}
    table = AblationTable(evaluation={"a": ev, "b": ev}, transfer={"a": {"two_petal": 0.0123}, "b": {"butterfly": 0.5}},
                          stale=frozenset({"b"}), floor={t: 0.02 * (k + 1) for k, t in enumerate(FULL_TASKS)},
                          missing=("x", "y"))
    lines = format_ablation_table(table).splitlines()
    assert lines[0].split() == ["student", *FULL_TASKS, "mean", "worst", "two-petal", "butterfly"]
    assert lines[1].split() == ["a", "0.0100", "0.0200", "0.0300", "0.0400", "0.0500", "0.0300", "0.0500",
                                "0.0123", "-"]
    assert lines[2].split()[-2:] == ["-", "stale"]  # a stale run shows no number
    assert lines[3].split()[-2:] == ["0.0600", "0.1000"]  # the floor's mean and worst
    assert not any(line.startswith("teacher") for line in lines)  # no teacher row without its runs
    assert lines[-2].startswith("stale: b's transfer runs")
    assert lines[-1] == "not shipped yet: x, y (python -m cabra_models sweep --recipes x y ...)"


def worker_settings_job(config: dict, seed: int, folder) -> dict:
    """A job that reports whether a dask worker (and its profiler thread) shares its process, and
    the malloc and thread environment it runs in."""
    import os
    import threading

    return {"profiler": any("Profile" in t.name or "profile" in t.name for t in threading.enumerate()),
            "in_worker": "distributed" in __import__("sys").modules,
            "malloc_trim": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
            "omp_threads": os.environ.get("OMP_NUM_THREADS")}


def test_local_cluster_workers_run_without_the_profiler_or_malloc_trimming(tmp_path):
    """dask's worker defaults slowed two side-by-side trainings 1.4x (``cabra_models.bench sweep``):
    the profiler takes the GIL 100 times a second, and the nanny's ``MALLOC_TRIM_THRESHOLD_``
    returns freed activations to the system every iteration. Our workers start with neither, and
    each job runs in a child process of its worker, where no dask thread runs at all."""
    import dask

    assert dask.config.get("distributed.worker.profile.enabled") is True  # dask's defaults, here
    assert "MALLOC_TRIM_THRESHOLD_" in dask.config.get("distributed.nanny.pre-spawn-environ")
    job = Job("settings", "tests.test_sweep:worker_settings_job", {}, 0)
    report = run_sweep([job], tmp_path, engine="local", n_workers=1, progress=False)
    assert report.finished[job.key] == {"profiler": False, "in_worker": False, "malloc_trim": None,
                                        "omp_threads": "1"}


def test_a_student_job_kept_without_its_demonstrations_records_them_again_and_resumes(tmp_path, monkeypatch):
    """A sweep checkpoint can travel without its demonstrations (they are the shipped teacher's,
    26 MB): the job records them again, bit for bit, and resumes where the checkpoint stopped."""
    import dataclasses
    import functools

    import torch

    import cabra_models.training.recipes as recipes
    import cabra_models.training.student as student_training
    from cabra_models.experiments.rollout import record_student_data
    from cabra_models.networks.student import StudentConfig
    from cabra_models.networks.teacher import Teacher, TeacherConfig
    from cabra_models.plant.tasks import DELAYS, FULL_TASKS
    from cabra_models.runtime import seeded
    from cabra_models.training.recipes import train_student_job

    with seeded(0):
        teacher = Teacher(TeacherConfig(n_hidden=8))  # stands in for the shipped teacher
    monkeypatch.setattr(recipes, "load_teacher", lambda *a, **k: teacher)
    # two tasks at one delay keep the test short; the seeds and the rest of the recording are the job's
    few = functools.partial(record_student_data, tasks=FULL_TASKS[:2], delays=DELAYS[:1])
    for module in (recipes, student_training):  # the job records them again; a fresh run records them first
        monkeypatch.setattr(module, "record_student_data", few)
    train = dict(iterations=2, batch_size=4, warm_iterations=1, eval_every=0, checkpoint_every=1, snapshot_every=0,
                 demo_noise=True, demo_seed=3)  # noisy demonstrations: the recording depends on its seed
    config = {"model": dataclasses.asdict(StudentConfig(n_hidden=16, n_codes=4)), "train": train}
    train_student_job(config, 0, tmp_path)
    demos = tmp_path / "demonstrations.pt"
    recorded = demos.read_bytes()
    demos.unlink()
    result = train_student_job({**config, "train": {**train, "iterations": 3}}, 0, tmp_path)
    assert demos.read_bytes() == recorded
    payload = torch.load(tmp_path / "checkpoint.pt", weights_only=False, map_location="cpu")
    assert payload["iteration"] == 3 and np.isfinite(result["mean"])
