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
                "python -m cabra_models ship-student runs/student/best.pt")

    fake = _fake_module(monkeypatch, "fake_figures.figX", prepare)
    specs = [fake, registry.select(["fig1"])[0]]
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO):
        rc = make_all.main(["--out", str(out), "--cache", str(cache_dir), "--quiet"],
                           registry=specs)
    assert rc == 1
    assert (out / "fig1.png").stat().st_size > 10_000
    img = matplotlib.image.imread(out / "fig1.png")
    assert img.shape[1] > 1500 and img.std() > 0.05  # full width at 300 dpi, not blank
    assert (out / "fig1.pdf").read_bytes()[:5] == b"%PDF-"
    assert not list(out.glob("figX.*"))
    text = caplog.text
    assert "figX" in text and "student/weights.safetensors" in text
    assert "python -m cabra_models ship-student runs/student/best.pt" in text
    rows = json.loads((out / "numbers.json").read_text())
    assert any(r["id"] == "fig1_placement_error_motif1" and r["ours"] <= 1e-9 for r in rows)


def test_make_all_exit_zero_when_all_render_and_only_selects(monkeypatch, tmp_path):
    calls = []
    ok = _fake_module(monkeypatch, "fake_figures.figOK",
                      lambda cache_dir=None, refresh=False: calls.append("ok"))
    bad = _fake_module(monkeypatch, "fake_figures.figBAD",
                       lambda cache_dir=None, refresh=False: 1 / 0)
    rc = make_all.main(["--only", "figOK", "--out", str(tmp_path), "--quiet", "--format", "png"],
                       registry=[ok, bad])
    assert rc == 0 and calls == ["ok"]
    assert (tmp_path / "figOK.png").exists() and not (tmp_path / "figBAD.png").exists()
    assert (tmp_path / "numbers.md").exists()
    # a figure that raises something other than MissingInput fails the run, the rest render
    rc = make_all.main(["--out", str(tmp_path), "--quiet", "--format", "png"], registry=[bad, ok])
    assert rc == 1
    assert make_all.main(["--only", "nope", "--quiet"], registry=[ok]) == 2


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
    assert "\\|dlambda\\|" in text  # a pipe inside a cell is escaped: 8 columns every row
    assert all(line.replace("\\|", "").count("|") == 9 for line in text.splitlines()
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
