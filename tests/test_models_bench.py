"""cabra_models.bench: the goal checks and the machine line (nothing is timed here)."""
from __future__ import annotations

import os

from cabra_models import bench


def test_goal_lines_say_met_only_on_the_right_side_of_each_bound():
    assert bench._goal_line("plant", 50.0).endswith("50.0x, met")
    assert bench._goal_line("plant", 40.9).endswith("40.9x, not met")
    assert bench._goal_line("teacher", 0.099).endswith("0.099 s, met")
    assert bench._goal_line("teacher", 0.181).endswith("0.181 s, not met")
    assert bench._goal_line("student", 0.51).endswith("not met")


def test_machine_line_names_cores_bfloat16_and_load():
    line = bench.machine()
    assert f"{os.cpu_count()} cores" in line and "bfloat16 matmul" in line and "load average" in line
    assert "GMAC/s at one thread" in line and "a page fault" in line


def test_page_fault_cost_is_a_positive_time_per_page():
    assert 0 < bench.page_fault_cost(mib=1, repeats=1) < 1e-3


def test_matmul_rate_is_a_positive_rate_of_the_shape_given():
    assert bench.matmul_rate(64, 32, 16, repeats=1) > 0


def test_adapter_layouts_agree_and_count_their_arithmetic():
    res = bench.bench_adapters(batch=6, hidden=8, n_codes=4, repeats=1)
    assert set(res) == {"per code", "slots merged", "padded bmm", "weights_mb"}
    assert res["per code"]["mmac"] == res["slots merged"]["mmac"] == 2 * 12 * 8 * 8 / 1e6
    assert res["padded bmm"]["mmac"] >= res["per code"]["mmac"] and 0 < res["weights_mb"] <= 2 * 4 * 8 * 8 * 4 / 1e6


def test_teacher_bench_splits_an_iteration_into_named_parts(capsys):
    res = bench.bench_teacher(batch=2, movement_steps=6, delay_steps=2, repeats=1)
    assert {"fused_fwd_bwd", "optimizer", "eager_fwd_bwd", "plant", "closed_loop", "noise", "steps",
            "page_faults"} <= set(res)
    assert all(best > 0 for best, _ in (res[k] for k in res if k not in ("steps", "page_faults")))
    assert res["page_faults"][0] >= 0
    bench._report_teacher(res, batch=2, threads=1)
    out = capsys.readouterr().out
    assert "of which the noise draws" in out and "page faults per iteration" in out and "a floor of" in out


def test_arithmetic_counts_grow_with_the_work_they_count():
    base = bench.student_arithmetic()
    assert base["float32"] == base["encoder LSTM"] + base["decoder loops"]
    double = bench.student_arithmetic(batch=64)
    assert all(abs(double[k] - 2 * base[k]) < 1e-9 for k in base)
    assert bench.student_arithmetic(n_codes=4)["after the loops"] < base["after the loops"]
    bare = bench.student_arithmetic(adapters=False)
    assert bare["encoder LSTM"] == base["encoder LSTM"] and bare["decoder loops"] < base["decoder loops"]
    assert bare["after the loops"] < base["after the loops"]
    assert abs(bench.teacher_arithmetic(steps=770) - 2 * bench.teacher_arithmetic()) < 1e-12


def test_page_faults_count_the_fresh_memory_a_call_touches():
    import mmap

    def touch_fresh_4mib():  # an anonymous mapping is fresh memory every time: 1024 pages of 4 KiB
        m = mmap.mmap(-1, 4 << 20)
        for offset in range(0, 4 << 20, 4096):
            m[offset] = 1
        m.close()

    assert bench._page_faults(touch_fresh_4mib) >= 1000
    assert bench._page_faults(lambda: None) < 100


def test_student_bench_times_both_decoders_and_counts_the_fused_iterations_page_faults():
    res = bench.bench_student(batch=2, steps=8, threads=1, repeats=1)
    assert set(res) == {"fused", "reference", "parts", "page_faults"}
    assert res["fused"][0] > 0 and res["reference"][0] > 0 and res["page_faults"] >= 0
    assert set(res["parts"]) == {"encoder forward", "decoder forward", "losses + backward", "optimizer"}


def test_ops_bench_times_torch_and_numpy_on_each_case():
    sizes = {"tanh": (3, 5), "product": (2, 4, 3)}
    res = bench.bench_ops(repeats=1, sizes=sizes)
    assert set(res) == set(sizes)
    assert all(r["torch_us"] > 0 and r["numpy_us"] > 0 for r in res.values())
