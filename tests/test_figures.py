"""figures/: Figure 1's content, that it renders, make_all's reporting, and the numbers report."""
import importlib
import json
import logging
import sys
import types

import matplotlib
import matplotlib.image

matplotlib.use("Agg")

import matplotlib as mpl  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from figures import fig1_thalamocortical as fig1  # noqa: E402
from figures import make_all, numbers, registry, style  # noqa: E402
from figures.paths import MissingInput, require  # noqa: E402


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def data(cache_dir):
    return fig1.prepare(cache_dir=cache_dir)


# ------------------------------------------------------------------ Figure 1 content

def test_fig1_targets_are_placed_to_1e9(data):
    assert data.targets.size == 4
    assert np.all(data.placement_error <= 1e-9)
    assert np.all(data.lemma_residual <= 1e-9)
    np.testing.assert_allclose(data.targets.real, 1.0)
    np.testing.assert_allclose(data.targets.imag,
                               2 * np.pi * np.array(data.config.freqs_hz) * data.config.tau)
    # the achieved eigenvalues really are in each motif's spectrum, conjugates included
    for k, lam in enumerate(data.targets):
        assert np.min(np.abs(data.eig_motif[k] - lam)) <= 1e-9
        assert np.min(np.abs(data.eig_motif[k] - np.conj(lam))) <= 1e-9


def test_fig1_fft_frequency_matches_target_within_one_bin(data):
    # recomputed here from the stored traces, independently of the module's own measurement
    c = data.config
    window = data.readout[:, data.t >= c.transient - 1e-12]
    spec = np.abs(np.fft.rfft(window - window.mean(axis=1, keepdims=True), axis=1))
    freqs = np.fft.rfftfreq(window.shape[1], c.dt)
    df = freqs[1]
    peaks = freqs[1 + np.argmax(spec[:, 1:], axis=1)]
    assert df <= 0.5
    np.testing.assert_array_less(np.abs(peaks - np.array(c.freqs_hz)), df + 1e-12)
    np.testing.assert_array_less(np.abs(data.fft_freq - np.array(c.freqs_hz)), data.fft_bin + 1e-12)
    # the four motifs oscillate at four different frequencies
    assert len(set(np.round(peaks, 6))) == 4


def test_fig1_other_eigenvalues_decay(data):
    # the placed pair must be the only mode on Re = 1; everything else strictly inside
    assert np.all(data.max_real_rest < 0.9)
    assert data.eig_J0.real.max() < 0.9
    # the oscillation has constant amplitude after the transient (marginal, not growing)
    late = data.t >= data.config.transient
    x = data.readout[:, late]
    half = x.shape[1] // 2
    np.testing.assert_allclose(np.abs(x[:, :half]).max(1), np.abs(x[:, half:]).max(1), rtol=0.02)


def test_fig1_guard_refuses_a_spectrum_that_crosses_re1():
    # at gain 1 the bulk reaches Re = 1; seed 1 has a non-placed eigenvalue past it
    with pytest.raises(RuntimeError, match=">= 1"):
        fig1.compute(fig1.Fig1Config(gain=1.0, seed=1, duration=0.6))


def test_fig1_is_seeded_and_cached(data, cache_dir):
    again = fig1.prepare(cache_dir=cache_dir)  # read back from the cache
    np.testing.assert_array_equal(again.readout, data.readout)
    assert again.config == data.config
    other = fig1.prepare(cache_dir=cache_dir, config=fig1.Fig1Config(seed=1, duration=1.0))
    assert not np.allclose(other.eig_J0, data.eig_J0[: other.eig_J0.size])
    assert len(list(cache_dir.glob("fig1-*.npz"))) == 2


def test_fig1_draws_three_labelled_panels(data):
    # the files themselves are checked in the make_all test below (PNG and PDF)
    fig = fig1.draw(data)
    assert isinstance(fig, Figure)
    ax_a, ax_b, ax_c = fig.axes
    assert ax_b.get_xlabel() and ax_b.get_ylabel() and ax_c.get_xlabel()
    assert len(ax_c.lines) == 4  # one readout trace per motif
    assert ax_b.get_legend() is not None
    assert {t.get_text() for ax in fig.axes for t in ax.texts} >= {"A", "B", "C"}


def test_fig1_numbers_per_motif(data):
    nums = fig1.numbers(data)
    ids = [n.id for n in nums]
    for k in range(1, 5):
        assert f"fig1_placement_error_motif{k}" in ids
        assert f"fig1_frequency_error_motif{k}" in ids
    assert all(n.paper_id is None and n.figure == "fig1" for n in nums)
    errs = {n.id: n.value for n in nums}
    assert max(v for i, v in errs.items() if "placement" in i) <= 1e-9
    assert max(abs(v) for i, v in errs.items() if "frequency" in i) <= data.fft_bin


# ------------------------------------------------------------------ make_all

def _fake_module(monkeypatch, name, prepare):
    mod = types.ModuleType(name)
    mod.prepare = prepare

    def draw(d):
        fig = Figure(figsize=(1, 1))
        fig.add_subplot().plot([0, 1])
        return fig

    mod.draw = draw
    mod.numbers = lambda d: []
    monkeypatch.setitem(sys.modules, name, mod)
    return registry.FigureSpec(name.split(".")[-1], name, "fake", fast=True)


def test_make_all_reports_missing_input_and_renders_the_rest(monkeypatch, tmp_path, cache_dir,
                                                              caplog):
    def prepare(cache_dir=None, refresh=False):
        require(tmp_path / "data" / "student" / "weights.safetensors",
                "python -m cabra_models ship-student runs/student/best.pt --dest data/student")

    fake = _fake_module(monkeypatch, "fake_figures.figX", prepare)
    specs = [fake, registry.select(["fig1"])[0]]
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO):
        rc = make_all.main(["--out", str(out), "--cache", str(cache_dir), "--quiet", "--jobs", "1"],
                           registry=specs)
    assert rc == 1
    assert (out / "fig1.png").stat().st_size > 10_000
    img = matplotlib.image.imread(out / "fig1.png")
    assert img.shape[1] > 1500 and img.std() > 0.05  # full width at 300 dpi, not blank
    assert (out / "fig1.pdf").read_bytes()[:5] == b"%PDF-"
    assert not list(out.glob("figX.*"))
    text = caplog.text
    assert "figX" in text and "student/weights.safetensors" in text
    assert "python -m cabra_models ship-student runs/student/best.pt --dest data/student" in text
    rows = json.loads((out / "numbers.json").read_text())
    assert any(r["id"] == "fig1_placement_error_motif1" and r["ours"] <= 1e-9 for r in rows)


def test_make_all_exit_zero_when_all_render_and_only_selects(monkeypatch, tmp_path):
    calls = []
    ok = _fake_module(monkeypatch, "fake_figures.figOK",
                      lambda cache_dir=None, refresh=False: calls.append("ok"))
    bad = _fake_module(monkeypatch, "fake_figures.figBAD",
                       lambda cache_dir=None, refresh=False: 1 / 0)
    # the fake modules live in this process only: --jobs 1 renders here
    rc = make_all.main(["--only", "figOK", "--out", str(tmp_path), "--quiet", "--format", "png", "--jobs", "1"],
                       registry=[ok, bad])
    assert rc == 0 and calls == ["ok"]
    assert (tmp_path / "figOK.png").exists() and not (tmp_path / "figBAD.png").exists()
    assert (tmp_path / "numbers.md").exists()
    # a figure that raises something other than MissingInput fails the run, the rest render
    rc = make_all.main(["--out", str(tmp_path), "--quiet", "--format", "png", "--jobs", "1"], registry=[bad, ok])
    assert rc == 1
    assert make_all.main(["--only", "nope", "--quiet"], registry=[ok]) == 2


_TIMED_FIGURE = """
import time
from pathlib import Path
from matplotlib.figure import Figure

LOG = Path({log!r})

def prepare(cache_dir=None, refresh=False):
    start = time.time()
    time.sleep({sleep})
    with LOG.open("a") as f:
        f.write(f"{{__name__}} {{start}} {{time.time()}}\\n")
    {fail}

def draw(data):
    return Figure(figsize=(1, 1))

def numbers(data):
    return []
"""


def test_make_all_jobs_render_side_by_side_and_in_dependency_order(monkeypatch, tmp_path):
    """--jobs 2: the two costly figures run at once (in spawned processes, so their modules must
    import there), the one that comes after them starts once both are done, and a figure that
    raises fails alone."""
    log = tmp_path / "log.txt"
    for name, sleep, fail in (("timed_a", 2.0, ""), ("timed_b", 2.0, ""), ("timed_c", 0.1, ""),
                              ("timed_bad", 0.1, "raise RuntimeError('boom')")):
        (tmp_path / f"{name}.py").write_text(_TIMED_FIGURE.format(log=str(log), sleep=sleep, fail=fail))
    monkeypatch.syspath_prepend(str(tmp_path))
    specs = [registry.FigureSpec("figC", "timed_c", "C", after=("figA", "figB"), cost=100),
             registry.FigureSpec("figA", "timed_a", "A", cost=10),
             registry.FigureSpec("figB", "timed_b", "B", cost=10),
             registry.FigureSpec("figBAD", "timed_bad", "bad", cost=1)]
    out = tmp_path / "out"
    rc = make_all.main(["--out", str(out), "--quiet", "--format", "png", "--jobs", "2"], registry=specs)
    assert rc == 1  # figBAD failed; the others rendered
    runs = {line.split()[0]: tuple(map(float, line.split()[1:])) for line in log.read_text().splitlines()}
    assert set(runs) == {"timed_a", "timed_b", "timed_c", "timed_bad"}
    (a0, a1), (b0, b1), (c0, _) = runs["timed_a"], runs["timed_b"], runs["timed_c"]
    assert a0 < b1 and b0 < a1, "the two costly figures did not overlap"
    assert c0 >= max(a1, b1), "figC started before the figures it comes after were done"
    md = (out / "numbers.md").read_text()
    assert "- figA: rendered" in md and "- figC: rendered" in md and "figBAD: failed" in md
    assert [o for o in md.splitlines() if o.startswith("- fig")][0].startswith("- figC")  # the report keeps the order


def test_make_all_fast_renders_every_fast_figure(tmp_path):
    """What CI renders: ``python -m figures.make_all --fast``, through the real registry."""
    fast = registry.select(fast_only=True)
    assert fast, "no figure is marked fast: CI would render nothing"
    out = tmp_path / "out"
    rc = make_all.main(["--fast", "--out", str(out), "--cache", str(tmp_path / "cache"),
                        "--quiet"])
    assert rc == 0
    md = (out / "numbers.md").read_text()
    for spec in fast:
        assert (out / f"{spec.name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / f"{spec.name}.pdf").read_bytes()[:5] == b"%PDF-"
        assert f"- {spec.name}: rendered" in md
    slow = {s.name for s in registry.FIGURES} - {s.name for s in fast}
    assert not [p for p in out.iterdir() if p.stem in slow]


def test_registry_modules_have_the_figure_protocol():
    names = [s.name for s in registry.FIGURES]
    assert len(names) == len(set(names)) and "fig1" in names
    for spec in registry.FIGURES:
        spec.load()  # raises if prepare/draw/numbers are missing
    with pytest.raises(KeyError, match="registered"):
        registry.select(["fig99"])


# ------------------------------------------------------------------ numbers report and style

def test_paper_numbers_copy_is_complete():
    paper = numbers.load_paper_numbers()
    by_id = {p["id"]: p for p in paper}
    assert len(by_id) == len(paper) == 30
    assert all(p["section"] for p in paper)
    assert by_id["overlap_teacher_offdiag_mean"]["value"] == 0.69
    assert by_id["dsa_student_circlecw_circleccw"]["value"] == 0.44
    assert by_id["transfer_twopetal_student"]["section"] == "§4.4"


def test_numbers_report_puts_ours_beside_the_paper(tmp_path):
    paper = numbers.load_paper_numbers()
    ours = [numbers.Number("fig5_overlap_teacher", "fig5", "teacher overlap", 0.7, "cos^2",
                           paper_id="overlap_teacher_offdiag_mean"),
            numbers.Number("fig1_x", "fig1", "only ours", 1e-15, "|dlambda|")]
    rows = numbers.build_report(ours, paper, status={"fig5": "rendered",
                                                     "fig3": "missing input data/x"})
    by_id = {r["id"]: r for r in rows}
    assert by_id["overlap_teacher_offdiag_mean"]["ours"] == 0.7
    assert by_id["overlap_teacher_offdiag_mean"]["paper"] == 0.69
    assert by_id["fig1_x"]["paper"] is None
    assert "missing input" in by_id["student_compound_hand_l1"]["status"]
    assert by_id["transfer_twopetal_student"]["status"] == "fig6 not registered yet"
    md, js = numbers.write_report(rows, tmp_path)
    text = md.read_text()
    assert "| fig1 | fig1_x |" in text and "| — |" in text
    assert "\\|dlambda\\|" in text  # a pipe inside a cell is escaped: 9 columns every row
    assert all(line.replace("\\|", "").count("|") == 10 for line in text.splitlines()
               if line.startswith("| "))
    assert json.loads(js.read_text()) == rows
    with pytest.raises(ValueError, match="paper_id"):
        numbers.build_report([numbers.Number("a", "fig1", "w", 1.0, "u", paper_id="nope")], paper)


def test_style_has_no_import_side_effects_and_restores():
    before = dict(mpl.rcParams)
    importlib.reload(style)
    assert dict(mpl.rcParams) == before
    with style.figure_style():
        assert mpl.rcParams["pdf.fonttype"] == 42
    assert dict(mpl.rcParams) == before


def test_missing_input_names_file_and_command(tmp_path):
    with pytest.raises(MissingInput) as info:
        require(tmp_path / "absent.nc", "python -m cabra_models rollout")
    assert info.value.path.name == "absent.nc"
    assert "python -m cabra_models rollout" in str(info.value)


# ------------------------------------------------------------------ Figures 2, 3, 4

from figures import fig2_framework as fig2  # noqa: E402
from figures import fig3_behavior as fig3  # noqa: E402
from figures import fig4_linear as fig4  # noqa: E402


@pytest.fixture(scope="module")
def tiny_nets():
    from cabra_models.networks.student import Student, StudentConfig
    from cabra_models.networks.teacher import Teacher, TeacherConfig
    from cabra_models.runtime import seeded

    with seeded(0):
        return Student(StudentConfig(n_hidden=8)), Teacher(TeacherConfig(n_hidden=8))


def _stand_in_history(n=3):
    tasks = ["FullReach", "Figure8"]
    ev = []
    for i in range(n):
        ranks = {"core_mean": 10.0 + i, "core_se": 0.5, "adapter_mean": 3.0 + 0.1 * i, "adapter_se": 0.2,
                 "union_mean": 8.0 + 2 * i, "union_se": 0.3}
        ev.append({"iteration": 100 * (i + 1), "tasks": {t: {"hand_l1": 0.1 / (i + 1) * (k + 1)}
                                                        for k, t in enumerate(tasks)},
                   "mean": float(np.mean([0.1 / (i + 1) * (k + 1) for k in range(2)])), "ranks": ranks})
    return {"eval": ev, "train": []}


@pytest.fixture(scope="module")
def tiny_fig_data(tiny_nets):
    student, teacher = tiny_nets
    cfg4 = fig4.Fig4Config(check_directions=(0.0, 2.0), check_delays=(25,), variant_directions=(0.0, 2.0), n_boot=2)
    return {"fig2": fig2.compute(student, teacher, fig2.SMALL),
            "fig3": fig3.compute(student, teacher, fig3.SMALL),
            "fig4": fig4.compute(_stand_in_history(), student, teacher, {"demo_seed": 0, "rank_time_stride": 10}, cfg4)}


def test_fig2_draws_every_panel_from_stand_in_data(tiny_fig_data):
    data = tiny_fig_data["fig2"]
    fig = fig2.draw(data)
    assert len(fig.axes) == 7
    assert {t.get_text() for ax in fig.axes for t in ax.texts} >= {"A", "B", "C"}
    ax_in, ax_arm, ax_task, ax_code, ax_b, ax_path, ax_act = fig.axes
    assert len(ax_in.lines) == 4  # speed, go cue, target x, target y
    np.testing.assert_allclose(ax_task.images[0].get_array(), data["task_probs"].values)
    np.testing.assert_allclose(ax_code.images[0].get_array(), data["code_probs"].values.reshape(-1, 10))
    # every posture is a two-link arm with the arm's own link lengths, ending at the recorded hand
    from cabra_models.plant.arm import ArmParams
    p = ArmParams()
    np.testing.assert_allclose(np.linalg.norm(data["posture_elbow"], axis=-1), p.l1)
    np.testing.assert_allclose(np.linalg.norm(data["posture_hand"] - data["posture_elbow"], axis=-1), p.l2,
                               atol=1e-6)
    np.testing.assert_allclose(data["posture_hand"], data["teacher_arm_hand"].values[data["posture"].values])
    nums = {n.id: n.value for n in fig2.numbers(data)}
    assert nums["fig2_task_prob_min"] == pytest.approx(min(float(data["task_probs"].sel(task=t, task_class=t))
                                                           for t in data["task"].values))


def test_fig3_heatmaps_share_one_log_scale_and_star_the_natural_pair(tiny_fig_data):
    data = tiny_fig_data["fig3"]
    fig = fig3.draw(data)
    tasks = list(data["task"].values)
    heat = [ax for ax in fig.axes if ax.images]
    assert len(heat) == len(tasks)
    norms = {(im.norm.vmin, im.norm.vmax) for ax in heat for im in ax.images}
    assert norms == {(float(data["forced"].min()), float(data["forced"].max()))}
    assert all(type(ax.images[0].norm).__name__ == "LogNorm" for ax in heat)
    for ax, task in zip(heat, tasks):
        np.testing.assert_allclose(ax.images[0].get_array(), data["forced"].sel(task=task).values)
        star = ax.collections[0].get_offsets()[0]
        t = data.sel(task=task)
        assert tuple(star) == (int(t["natural_ret"]) - 5, int(t["natural_ext"]))
    paths = [ax for ax in fig.axes if not ax.images and ax.lines]
    assert len(paths) == len(tasks)
    ex = paths[0].lines[0].get_xydata()
    np.testing.assert_allclose(ex, data["teacher_hand"].sel(task=tasks[0]).isel(shown=0).values)
    assert paths[0].lines[1].get_linestyle() == "--"


def test_fig3_natural_pair_and_sharing_cost_from_the_table(tiny_fig_data):
    data = tiny_fig_data["fig3"]
    nums = {n.id: n for n in fig3.numbers(data)}
    assert nums["fig3_hand_l1_mean"].value == pytest.approx(float(data["hand_l1"].mean()))
    assert nums["fig3_extension_codes_distinct"].value == len(set(data["natural_ext"].values.tolist()))
    for task in data["task"].values:
        t = data.sel(task=task)
        assert float(t["natural_cell"]) == pytest.approx(float(t["forced"].sel(ext=int(t["natural_ext"]),
                                                                               ret=int(t["natural_ret"]))))
    # sharing two retraction codes can never beat each task's best retraction code
    rows = np.stack([data["forced"].sel(task=t, ext=int(data["natural_ext"].sel(task=t))).values
                     for t in data["task"].values])
    assert data.attrs["share_hand_l1"] >= rows.min(1).mean() - 1e-12


def test_fig4_draws_the_history_and_the_rank_definitions(tiny_fig_data):
    data = tiny_fig_data["fig4"]
    hist = _stand_in_history()
    fig = fig4.draw(data)
    ax_a, ax_b, ax_c = fig.axes
    np.testing.assert_allclose(ax_a.lines[-1].get_ydata(), [e["mean"] for e in hist["eval"]])
    assert ax_a.get_yscale() == "log"
    core = ax_b.lines[0]
    np.testing.assert_allclose(core.get_xdata(), [100, 200, 300])
    np.testing.assert_allclose(core.get_ydata(), [e["ranks"]["core_mean"] for e in hist["eval"]])
    # the SE band is mean +- se
    band = ax_b.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == pytest.approx(10.0 - 0.5) and band.max() == pytest.approx(12.0 + 0.5)
    assert len(ax_c.patches) == 3 * len(fig4.RANK_VARIANTS)
    nums = {n.id: n for n in fig4.numbers(data)}
    assert nums["fig4_rank_core_history"].value == 12.0 and nums["fig4_rank_core_history"].paper_id == "effective_rank_core"
    assert nums["fig4_rank_union_recomputed"].value == float(data["check_rank"].sel(kind="union"))


def test_figure_and_numbers_read_one_prepare_result(monkeypatch, tmp_path, tiny_fig_data):
    """make_all prepares once; draw and numbers get that same object, for each of Figures 2-4."""
    for name, mod in (("fig2", fig2), ("fig3", fig3), ("fig4", fig4)):
        seen = {"prepare": 0, "draw": [], "numbers": []}
        data = tiny_fig_data[name]

        def prepare(cache_dir=None, refresh=False, data=data, seen=seen):
            seen["prepare"] += 1
            return data

        draw, nums = mod.draw, mod.numbers
        monkeypatch.setattr(mod, "prepare", prepare)
        monkeypatch.setattr(mod, "draw", lambda d, seen=seen, draw=draw: (seen["draw"].append(d), draw(d))[1])
        monkeypatch.setattr(mod, "numbers", lambda d, seen=seen, nums=nums: (seen["numbers"].append(d), nums(d))[1])
        spec = registry.select([name])[0]
        o = make_all.render(spec, tmp_path, tmp_path / "cache", formats=("png",))
        assert o.ok, o.message
        assert seen["prepare"] == 1 and seen["draw"][0] is data and seen["numbers"][0] is data
        assert o.numbers and all(n.figure == name for n in o.numbers)


@pytest.mark.parametrize("mod", [fig2, fig3])
def test_prepare_caches_and_the_cache_gives_the_same_data(mod, tmp_path):
    first = mod.prepare(tmp_path, config=mod.SMALL)
    files = list(tmp_path.glob(f"{mod.NAME}-*.nc"))
    assert len(files) == 1
    again = mod.prepare(tmp_path, config=mod.SMALL)
    xr.testing.assert_identical(again, first)
    assert [n.value for n in mod.numbers(again)] == [n.value for n in mod.numbers(first)]


def test_fig4_prepare_reproduces_the_recorded_end_ranks(tmp_path):
    """prepare() reads the shipped history and recomputes from the shipped weights (a few directions
    here; make_all uses training's whole held-out set, where the recomputed ranks equal the history's)."""
    data = fig4.prepare(tmp_path, config=fig4.SMALL)
    assert int(data["iteration"][-1]) == 6750
    assert 0 < float(data["check_rank"].sel(kind="adapter")) < float(data["check_rank"].sel(kind="core"))
    assert (data["variant_rank"] >= 1).all() and (data["variant_rank"] <= 256).all()
    assert data.attrs["student_hash"] == __import__("cabra_models.persistence.checkpoint", fromlist=["x"]).weights_hash(
        __import__("cabra_models.persistence.zoo", fromlist=["x"]).load_student())


def test_gallery_has_each_figure_caption_and_numbers(monkeypatch, tmp_path, cache_dir):
    def prepare(cache_dir=None, refresh=False):
        require(tmp_path / "absent.nc", "python -m make-it")

    fake = _fake_module(monkeypatch, "fake_figures.figM", prepare)
    out = tmp_path / "out"
    make_all.main(["--out", str(out), "--cache", str(cache_dir), "--quiet", "--format", "png",
                   "--thumbnails", str(tmp_path / "thumbs"), "--jobs", "1"],
                  registry=[registry.select(["fig1"])[0], fake])
    thumbs = sorted((tmp_path / "thumbs").iterdir())
    assert [p.name for p in thumbs] == ["fig1_thumb.png"] and thumbs[0].stat().st_size <= 60_000
    assert matplotlib.image.imread(thumbs[0]).shape[1] == 640
    page = (out / "index.html").read_text()
    assert "<img src='fig1.png'" in page and "<h4>Panels</h4>" in page
    assert "fig1_placement_error_motif1" in page and "python -m make-it" in page
    assert page.index("id='fig1'") < page.index("id='figM'")
    html = make_all.caption_html("Lead line.\n\nPanels\n------\nA\n    Shows ``x``.\n\n- a\n  b\n- c\n\n"
                                 "Examples\n--------\n>>> 1\n")
    assert html == ('<p class="lead">Lead line.</p>\n<h4>Panels</h4>\n<p><b>A</b> Shows <code>x</code>.</p>\n'
                    "<ul><li>a b</li><li>c</li></ul>")
