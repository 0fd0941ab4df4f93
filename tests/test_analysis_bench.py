"""cabra_analysis.bench: the command's options (the backends are faked; nothing is timed)."""

import json

import pytest

from cabra_analysis import bench


def fake_report(backend, value):
    matrix = [[0.0 if i == j else value for j in range(3)] for i in range(3)]
    return dict(backend=backend, seconds=10.0 if backend == "cabra" else 100.0, matrix=matrix,
                maxrss_mb_before=1.0, maxrss_mb=2.0, rotated=1e-12, rotated_seconds=1.0)


@pytest.fixture
def fake_backends(monkeypatch):
    calls = []

    def run_backend(backend, quick=False, seed=0, threads=2):
        calls.append(backend)
        return fake_report(backend, 0.5 if backend == "cabra" else 0.6)

    monkeypatch.setattr(bench, "run_backend", run_backend)
    monkeypatch.setattr(bench, "_time_rank_overlap", lambda cfg, seed: dict(
        rank_seconds=0.0, overlap_seconds=0.0, rank_mean=[], overlap_offdiag_mean=0.0))
    return calls


def test_saved_dsa_metric_report_is_reused_without_running_it(tmp_path, fake_backends):
    path = tmp_path / "dsa_metric.json"
    first = bench.main(["--quick", "--save-dsa-metric", str(path)])
    assert fake_backends == ["cabra", "dsa-metric"]
    saved = json.loads(path.read_text())
    assert saved["setup"] == dict(quick=True, seed=0, threads=1)
    second = bench.main(["--quick", "--dsa-metric-from", str(path)])
    assert fake_backends == ["cabra", "dsa-metric", "cabra"]  # dsa-metric not run again
    for key in ("speedup", "max_abs_difference", "max_ours_above", "max_ours_below"):
        assert second[key] == pytest.approx(first[key])
    assert second["speedup"] == pytest.approx(10.0)
    assert second["max_ours_above"] == pytest.approx(-0.1)  # ours below theirs everywhere


def test_saved_report_for_other_settings_is_refused(tmp_path, fake_backends):
    path = tmp_path / "dsa_metric.json"
    bench.main(["--quick", "--save-dsa-metric", str(path)])
    with pytest.raises(SystemExit, match="written for"):
        bench.main(["--quick", "--seed", "1", "--dsa-metric-from", str(path)])
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--skip-dsa-metric", "--dsa-metric-from", str(path)])
