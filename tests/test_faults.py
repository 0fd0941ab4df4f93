"""Fault injection: writers killed mid-write or out of disk, flipped bytes, concurrent writers, a dying
sweep worker, and inputs the metrics cannot measure. Each case once lost or corrupted a file, or
returned a wrong number without an error."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import xarray as xr

from cabra_analysis import dsa, rollouts
from cabra_analysis.files import atomic_output, checksum_file
from cabra_analysis.rank import effective_rank
from cabra_analysis.subspace import random_overlap_baseline, subspace_overlap

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, **kwargs)


def _flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def _tensor_offset(path: Path) -> int:
    """An offset inside the largest tensor's bytes of a torch.save file (stored uncompressed)."""
    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    with open(path, "rb") as f:
        f.seek(info.header_offset + 26)
        n_name, n_extra = np.frombuffer(f.read(4), dtype="<u2")
    return info.header_offset + 30 + int(n_name) + int(n_extra) + info.file_size // 2


# -- writes ------------------------------------------------------------------------------------------


def test_a_writer_killed_mid_write_leaves_the_old_file_and_its_temporary_is_cleaned(tmp_path):
    path = tmp_path / "big.bin"
    path.write_bytes(b"old")
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import time
        from cabra_analysis.files import atomic_output
        with atomic_output({str(path)!r}) as tmp:
            with open(tmp, "wb") as f:
                f.write(b"x" * 1000)
                f.flush()
                print("writing", flush=True)
                time.sleep(60)
    """)], stdout=subprocess.PIPE, cwd=ROOT)
    assert proc.stdout.readline().strip() == b"writing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert path.read_bytes() == b"old"
    orphans = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert len(orphans) == 1  # the killed writer could not clean up ...
    with atomic_output(path) as tmp:
        tmp.write_bytes(b"new")
    assert path.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["big.bin"]  # ... the next


def test_a_full_disk_leaves_the_old_rollouts_whole(tmp_path):
    path = tmp_path / "r.nc"
    small = rollouts.synthetic_rollouts(n_tasks=1, n_conditions=2, n_repeats=1, n_time=5)
    rollouts.save_rollouts(small, path)
    before = path.read_bytes()
    out = _run(f"""
        import resource, signal
        from cabra_analysis import rollouts
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead
        big = rollouts.synthetic_rollouts(n_tasks=4, n_conditions=16, n_repeats=4, n_time=200, n_units=64)
        resource.setrlimit(resource.RLIMIT_FSIZE, (len(open({str(path)!r}, "rb").read()) + 4096,) * 2)
        rollouts.save_rollouts(big, {str(path)!r})
    """)
    assert out.returncode != 0
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["r.nc"]
    assert rollouts.load_rollouts(path).identical(rollouts.load_rollouts(path))


# -- reads -------------------------------------------------------------------------------------------


def test_a_damaged_figure_cache_is_recomputed_not_drawn(tmp_path, caplog):
    from figures.paths import cache_file, cached_dataset

    calls = []

    def compute():
        calls.append(1)
        return xr.Dataset({"hand": ("t", np.linspace(0, 0.3, 1000))})

    first = cached_dataset("demo", {"n": 1}, compute, tmp_path)
    path = cache_file("demo", {"n": 1}, tmp_path, suffix=".nc")
    assert checksum_file(path).exists()
    _flip(path, path.stat().st_size - 4000)  # inside the data
    again = cached_dataset("demo", {"n": 1}, compute, tmp_path)
    assert len(calls) == 2 and again.identical(first) and "does not match its checksum" in caplog.text
    path.write_bytes(path.read_bytes()[:100])  # truncated (a killed writer of the old code)
    checksum_file(path).unlink()
    assert cached_dataset("demo", {"n": 1}, compute, tmp_path).identical(first) and len(calls) == 3


def test_damaged_transfer_results_are_refused(tmp_path):
    from cabra_models.experiments.transfer import load_transfer, save_transfer

    ds = xr.Dataset({"loss": (("network", "step"), np.random.default_rng(0).random((2, 50)))},
                    coords={"network": ["teacher", "student"]})
    path = save_transfer(ds, tmp_path / "t.nc")
    assert load_transfer(path)["loss"].equals(ds["loss"])
    _flip(path, path.stat().st_size // 2)
    with pytest.raises(ValueError, match="do not match their checksum"):
        load_transfer(path)
    for shipped in (ROOT / "data" / "transfer").glob("*.nc"):  # what ships carries its checksum
        assert checksum_file(shipped).exists(), shipped


def _tiny_student_run(folder: Path) -> Path:
    from cabra_models.networks.student import StudentConfig
    from cabra_models.training.student import StudentTrainConfig, train_student
    from tests.stand_ins import student_data, student_demonstrations

    data = student_data(student_demonstrations())
    train_student(folder, None, StudentConfig(n_hidden=16, n_codes=4), StudentTrainConfig(
        iterations=2, batch_size=4, eval_every=0, checkpoint_every=1, log_every=1, snapshot_every=0), data=data,
        progress=False)
    return folder


def test_flipped_bytes_in_a_checkpoint_or_the_demonstrations_are_refused_on_resume(tmp_path):
    from cabra_models.persistence.checkpoint import CheckpointError, load_checkpoint
    from cabra_models.persistence.demonstrations import load_demonstrations

    run = _tiny_student_run(tmp_path / "run")
    load_checkpoint(run / "checkpoint.pt", "student")  # whole: loads
    for name, load in (("checkpoint.pt", lambda p: load_checkpoint(p, "student")),
                       ("demonstrations.pt", load_demonstrations)):
        path = run / name
        good = path.read_bytes()
        _flip(path, _tensor_offset(path))
        with pytest.raises(CheckpointError, match="does not match its checksum"):
            load(path)
        path.write_bytes(good)


def test_shipped_files_read_alone_go_through_the_manifest(tmp_path):
    from cabra_models.persistence.checkpoint import CheckpointError, shipped_file
    from cabra_models.persistence.zoo import load_student

    folder = tmp_path / "student"
    shutil.copytree(ROOT / "data" / "student", folder, ignore=shutil.ignore_patterns("snapshots", "seeds"))
    history = json.loads((folder / "history.json").read_text())
    history["eval"][-1]["mean"] = 0.001  # an edited value
    (folder / "history.json").write_text(json.dumps(history))
    with pytest.raises(CheckpointError, match="does not match its checksum"):
        shipped_file(folder, "history.json")
    manifest = json.loads((ROOT / "data" / "student" / "manifest.json").read_text())
    del manifest["files"]["config.json"]
    shutil.copy2(ROOT / "data" / "student" / "history.json", folder / "history.json")
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match=r"does not list \['config.json'\]"):
        load_student(folder)


@pytest.mark.parametrize("field, value, error, message", [
    ("n_hidden", "256", TypeError, "StudentConfig.n_hidden: expected int, got '256'"),
    ("use_adapters", "False", TypeError, "StudentConfig.use_adapters: expected bool"),
    ("tau_z", None, TypeError, "StudentConfig.tau_z: expected float, got None"),
    ("tau_z", -0.1, ValueError, r"StudentConfig.tau_z: expected a number > 0, got -0.1"),
    ("beta_z", float("nan"), ValueError, "StudentConfig.beta_z: expected a number >= 0"),
])
def test_configs_are_validated_by_field_on_load(tmp_path, field, value, error, message):
    from cabra_models.persistence.checkpoint import sha256
    from cabra_models.persistence.zoo import load_student

    folder = tmp_path / "student"
    shutil.copytree(ROOT / "data" / "student", folder, ignore=shutil.ignore_patterns("snapshots", "seeds"))
    info = json.loads((folder / "config.json").read_text())
    info["config"][field] = value
    (folder / "config.json").write_text(json.dumps(info))
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["files"]["config.json"] = sha256(folder / "config.json")  # a consistent edit: the value is the fault
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(error, match=message):
        load_student(folder)


# -- concurrent writers ------------------------------------------------------------------------------


def test_a_second_training_into_one_run_folder_is_refused(tmp_path):
    from cabra_models.persistence.run_lock import run_lock

    folder = tmp_path / "run"
    with run_lock(folder, "test"):
        out = _run(f"""
            from pathlib import Path
            from tests.test_faults import _tiny_student_run
            _tiny_student_run(Path({str(folder)!r}))
        """)
    assert out.returncode != 0 and "another process is writing into this run folder" in out.stderr
    assert not (folder / "checkpoint.pt").exists() and not (folder / "demonstrations.pt").exists()


def test_a_sweep_job_may_train_into_the_folder_it_holds(tmp_path):
    """A sweep job holds its folder's lock, waiting for it, and the training it runs takes the same
    lock, refusing to wait: one process, one re-entrant lock. filelock 4 refused the second with
    'Singleton lock instances cannot be initialized with differing arguments', failing every
    training sweep job before its first iteration."""
    from cabra_models.persistence.run_lock import run_lock

    with run_lock(tmp_path, "sweep job", wait=True), run_lock(tmp_path, "student training"):
        other = _run(f"""
            from cabra_models.persistence.run_lock import run_lock
            run_lock({str(tmp_path)!r}, "x").__enter__()
        """)
    assert other.returncode != 0 and "another process is writing into this run folder" in other.stderr
    with run_lock(tmp_path, "again"):  # released by both
        pass


def test_a_sweep_started_twice_on_one_root_runs_each_job_once(tmp_path):
    code = f"""
        from cabra_models.training.sweep import Job, run_sweep
        jobs = [Job("count", "cabra_models.training.sweep:demo_job", {{"scale": 1.0, "steps": 10, "sleep": 0.1}}, s)
                for s in (0, 1)]
        report = run_sweep(jobs, {str(tmp_path)!r}, engine=None, progress=False)
        print(sorted(r["resumed_from"] for r in report.finished.values()), len(report.failed))
    """
    a = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    time.sleep(0.5)
    b = _run(code)
    assert a.wait() == 0 and b.returncode == 0, b.stderr
    assert a.stdout.read().strip() == "[0, 0] 0" and b.stdout.strip() == "[0, 0] 0"
    for key in tmp_path.glob("count-*"):  # each job counted its ten steps once: no second run resumed it
        assert json.loads((key / "progress.json").read_text())["done"] == 10


def test_a_job_that_kills_its_worker_is_reported_and_the_sweep_finishes(tmp_path):
    from cabra_models.training.sweep import Job, run_sweep

    jobs = [Job("demo", "cabra_models.training.sweep:demo_job", {"scale": 1.0}, 0),
            Job("dies", "cabra_models.training.sweep:demo_job", {"scale": 1.0, "kill": True}, 0),
            Job("demo", "cabra_models.training.sweep:demo_job", {"scale": 2.0}, 0)]
    report = run_sweep(jobs, tmp_path, engine="local", n_workers=2, progress=False)
    assert list(report.failed) == [jobs[1].key] and len(report.finished) == 2
    assert "killed by SIGKILL" in report.failed[jobs[1].key]


# -- inputs the metrics cannot measure -----------------------------------------------------------------

RNG = np.random.default_rng(0)
BASE = RNG.standard_normal((4, 30, 5)).cumsum(1)


@pytest.mark.parametrize("case, data, message", [
    ("constant", np.ones((4, 30, 5)), "zero variance"),
    ("underflow", BASE * 1e-300, "zero variance|underflow"),
    ("overflow", BASE * 1e200, "overflow|too large"),
])
def test_degenerate_data_is_refused_alike_by_rank_overlap_and_dsa(case, data, message):
    with pytest.raises(ValueError, match=message):
        effective_rank(data, n_boot=1)
    with pytest.raises(ValueError, match=message):
        subspace_overlap([data, BASE], m=2)
    with pytest.raises(ValueError, match=message):
        dsa.compare(data, BASE, n_delays=2, rank=4, progress=False)


def test_more_components_than_samples_are_refused_alike():
    few = BASE[:1, :3]  # three samples of five features
    with pytest.raises(ValueError, match="larger than the number of samples"):
        subspace_overlap([few, few], m=4)
    with pytest.raises(ValueError, match=r"rank|samples"):
        dsa.compare(few, few, n_delays=1, rank=4, progress=False)


@pytest.mark.parametrize("call, message", [
    (lambda: random_overlap_baseline(20, 4, chunk=-1), "chunk"),
    (lambda: dsa.compare(BASE, BASE, n_delays=2, rank=4, n_restarts=-1, progress=False), "n_restarts"),
    (lambda: dsa.compare(BASE, BASE, n_delays=2, rank=4, lamb=-1.0, progress=False), "lamb"),
    (lambda: rollouts.validate_rollouts(rollouts.synthetic_rollouts(n_time=5).drop_vars("hidden"),
                                        required="hidden"), r"missing variable\(s\) \['hidden'\]"),
])
def test_invalid_parameters_are_refused_by_name(call, message):
    with pytest.raises((ValueError, TypeError), match=message):
        call()


def test_provenance_records_the_restarts_used():
    a = dsa.compare(BASE, BASE[:, :, ::-1], n_delays=2, rank=4, progress=False)
    b = dsa.compare(BASE, BASE[:, :, ::-1], n_delays=2, rank=4, n_restarts=3, progress=False)
    assert a.attrs["n_restarts"] != b.attrs["n_restarts"]


def test_torch_checkpoints_stay_loadable_with_weights_only(tmp_path):
    """The checksum is a plain string entry: checkpoints still load with weights_only=True."""
    run = _tiny_student_run(tmp_path / "run")
    payload = torch.load(run / "checkpoint.pt", weights_only=True)
    assert isinstance(payload["checksum"], str) and len(payload["checksum"]) == 64
