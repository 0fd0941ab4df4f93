"""Figure 5 (figures/fig5_*.py) on tiny stand-in rollouts (no models, seconds).

What the real figure computes from the shipped models is checked by its numbers report
(``python -m figures.make_all --only fig5``); here the machinery: the matrices' properties,
the drawing, the claims' logic, that a dsa-metric result from other inputs is refused, the
sensitivity table's baseline, and that the shipped rollouts carry the trials' epochs.
"""
import json
import re
from dataclasses import replace

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from figures import fig5_analysis as analysis  # noqa: E402
from figures import fig5_dsa_metric as dm  # noqa: E402
from figures import fig5_dsa_subspaces as fig5  # noqa: E402
from figures import fig5_sensitivity as sens  # noqa: E402
from figures import rollout_cache, style  # noqa: E402
from figures.numbers import build_report, load_paper_numbers  # noqa: E402
from figures.paths import MissingInput  # noqa: E402
from figures.rollout_cache import NETWORKS, StaleInput  # noqa: E402
from tests import stand_ins  # noqa: E402


@pytest.fixture(scope="module")
def config():
    return stand_ins.fig5_tiny_config()


@pytest.fixture(scope="module")
def inputs(config):
    return stand_ins.fig5_rollouts(config, seed=0)


@pytest.fixture(scope="module")
def data():
    return stand_ins.fig5_data()


def test_overlap_matrices_symmetric_with_ones_on_the_diagonal(data):
    for network in NETWORKS:
        ov = data.matrices[f"overlap_{network}"].values
        np.testing.assert_allclose(ov, ov.T, atol=1e-12)
        np.testing.assert_allclose(np.diag(ov), 1.0, atol=1e-10)
        off = ov[~np.eye(5, dtype=bool)]
        assert (off > 0).all() and (off < 1 - 1e-6).all()  # distinct random subspaces
        D = data.matrices[f"dsa_{network}"].values
        np.testing.assert_allclose(D, D.T)
        np.testing.assert_array_equal(np.diag(D), 0.0)
        assert (D[~np.eye(5, dtype=bool)] > 0).all()
    chance = data.matrices.attrs["chance_student"]
    assert chance == pytest.approx(data.config.m_student / data.config.n_units, abs=0.03)


def test_the_epochs_are_the_rollouts_epoch_coordinate(inputs, config):
    teacher = inputs[0]
    states = analysis.select_states(teacher, "teacher", config)
    movement = np.flatnonzero(teacher["epoch"].values == "movement")
    assert states.sizes["time"] == config.movement_steps == movement.size
    np.testing.assert_array_equal(states["time"], teacher["time"][movement])
    go = 25 + config.delay_steps  # sample t + 1 follows step t: the movement's samples follow the go cue
    assert movement[0] == go + 1 and movement[-1] == go + config.movement_steps
    halves = [analysis.select_states(teacher, "teacher", replace(config, epoch=e))["time"].values
              for e in ("extension", "retraction")]
    np.testing.assert_array_equal(np.concatenate(halves), states["time"])
    assert halves[0].size == halves[1].size == config.movement_steps // 2
    whole = analysis.select_states(teacher, "teacher", replace(config, epoch="trial"))
    assert whole.sizes["time"] == teacher.sizes["time"] - 1  # all but the reset sample
    # rollouts without the coordinate are refused, not given a timeline rebuilt by hand
    with pytest.raises(ValueError, match="no 'epoch' coordinate"):
        analysis.select_states(teacher.drop_vars("epoch"), "teacher", config)
    with pytest.raises(ValueError, match="epoch: expected"):
        analysis.select_states(teacher, "teacher", replace(config, epoch="delay"))
    core = analysis.select_states(inputs[1], "student", replace(config, student_state="core"))
    assert not np.allclose(core, analysis.select_states(inputs[1], "student", config))
    with pytest.raises(ValueError, match="student_state"):
        analysis.select_states(inputs[1], "student", replace(config, student_state="cell"))


def test_the_shipped_rollouts_share_the_trials_epochs():
    """The teacher's rollouts get the epoch coordinate of the student's on the same trials."""
    conditions = rollout_cache.RolloutConditions(tasks=("FullCircleClk",), n_directions=1, repeats=1)
    teacher, student = rollout_cache.shipped_rollouts(conditions, "test", cache_dir=None)
    np.testing.assert_array_equal(teacher["epoch"].values, student["epoch"].values)
    movement = np.flatnonzero(teacher["epoch"].values == "movement")
    go = int(student.attrs["go_step"])
    assert movement[0] == go + 1 and movement[-1] == go + conditions.movement_steps
    other = teacher.assign_attrs(delay_steps=25)
    with pytest.raises(ValueError, match="not the student's"):
        rollout_cache._with_trial_epochs(other, student)


def test_figure_renders_with_both_solvers(tmp_path, inputs, config):
    dm_path = tmp_path / "dm.nc"
    # backend "cabra" stands in for dsa-metric here: the package's Adam loop takes minutes
    dm.write_dsa_metric(dm_path, *inputs, config, backend="cabra", progress=False)
    data = fig5.prepare(tmp_path / "cache", config=config, inputs=inputs, dsa_metric_path=dm_path)
    fig = fig5.draw(data)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 6  # four matrices, two colour bars
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert sum("(" in t for t in texts) == 20  # every off-diagonal cell shows the second solver
    cbar = fig.axes[-1]
    marks = sorted(line.get_ydata()[0] for line in cbar.lines)
    np.testing.assert_allclose(marks, sorted(data.matrices.attrs[f"chance_{n}"] for n in NETWORKS))
    path = style.save(fig, tmp_path, "fig5", ("png",))[0]
    img = matplotlib.image.imread(path)
    assert img.std() > 0.05
    # read back from the cache: the same numbers
    again = fig5.prepare(tmp_path / "cache", config=config, inputs=inputs, dsa_metric_path=dm_path)
    xr.testing.assert_identical(again.matrices, data.matrices)
    assert len(list((tmp_path / "cache").glob("fig5-*.nc"))) == 1


def test_dsa_metric_result_is_refused_for_other_inputs(tmp_path, inputs, config):
    dm_path = tmp_path / "dm.nc"
    with pytest.raises(MissingInput, match=re.escape(dm.DSA_METRIC_COMMAND)):
        dm.load_dsa_metric(dm_path, *inputs, config)
    written = dm.write_dsa_metric(dm_path, *inputs, config, backend="cabra", progress=False)
    got = dm.load_dsa_metric(dm_path, *inputs, config)
    xr.testing.assert_equal(got["teacher"], written["teacher"])
    assert got.attrs["command"] == dm.DSA_METRIC_COMMAND
    # other weights: the hash in its attrs does not match
    teacher, student = inputs
    other = student.copy()
    other.attrs = dict(student.attrs, checkpoint_hash="another-student")
    with pytest.raises(StaleInput, match="student_weights") as err:
        dm.load_dsa_metric(dm_path, teacher, other, config)
    assert isinstance(err.value, MissingInput) and dm.DSA_METRIC_COMMAND in str(err.value)
    # other conditions or DSA parameters
    with pytest.raises(StaleInput, match="m_student"):
        dm.load_dsa_metric(dm_path, teacher, student, replace(config, m_student=3))
    # the same attrs but other rollouts: the fingerprint does not match
    moved = teacher.copy()
    moved["hidden"] = teacher["hidden"] * (1 + 1e-3)
    with pytest.raises(StaleInput, match="teacher's states differ"):
        dm.load_dsa_metric(dm_path, moved, student, config)
    # rounding far below the tolerance (another CPU) is accepted
    close = teacher.copy()
    close["hidden"] = teacher["hidden"] * (1 + 1e-7)
    dm.load_dsa_metric(dm_path, close, student, config)
    # prepare() refuses it too, before any work
    with pytest.raises(StaleInput):
        fig5.prepare(None, config=config, inputs=(teacher, other), dsa_metric_path=dm_path,
                     use_cache=False)


def test_numbers_cover_every_figure5_number_of_the_paper(data):
    nums = fig5.numbers(data)
    paper_fig5 = {p["id"] for p in load_paper_numbers() if p["figure"] == "fig5"}
    # the tiny data use m = 3 / 4, so the two chance numbers named for m = 12 / 25 are not theirs
    ours = {n.paper_id for n in nums if n.paper_id}
    assert paper_fig5 - ours == {"overlap_chance_m12", "overlap_chance_m25"}
    full = fig5.numbers(fig5.Fig5Data(fig5.Fig5Config(), data.matrices, data.boot))
    assert paper_fig5 <= {n.paper_id for n in full if n.paper_id}
    rows = build_report(full, status={"fig5": "rendered"})
    assert all(r["status"] == "ok" for r in rows if r["figure"] == "fig5" and r["paper"] is not None)
    assert all(n.figure == "fig5" for n in nums)
    ids = [n.id for n in nums]
    assert len(ids) == len(set(ids))
    claims = [n for n in nums if n.id.startswith("fig5_claim_")]
    assert len(claims) >= 6 and all(n.value in (0.0, 1.0) for n in claims)


def _with_student_dsa(data, same, opposite):
    """data with the student's exact DSA set to `same` on the same-sense pairs, `opposite` on
    the opposite-sense pairs, and 0.2 elsewhere."""
    M = data.matrices["dsa_student"].copy(data=np.full((5, 5), 0.2))
    np.fill_diagonal(M.values, 0.0)
    for pairs, v in ((analysis.SAME_SENSE, same), (analysis.OPPOSITE_SENSE, opposite)):
        for a, b, _ in pairs:
            M.loc[{"task": a, "task_other": b}] = v
            M.loc[{"task": b, "task_other": a}] = v
    mats = data.matrices.copy()
    mats["dsa_student"] = M
    return fig5.Fig5Data(data.config, mats, data.boot)


def test_rotational_sense_claim_follows_the_data(data):
    spread = float(data.boot["difference"].std("bootstrap", ddof=1))
    assert spread > 0
    claim = lambda d: {n.id: n for n in fig5.numbers(d)}  # noqa: E731
    yes = claim(_with_student_dsa(data, 0.1, 0.1 + 3 * spread))
    assert yes["fig5_claim_rotational_sense"].value == 1.0
    assert yes["fig5_claim_sense_pairs_ordered"].value == 1.0
    assert yes["fig5_sense_difference"].value == pytest.approx(3 * spread)
    weak = claim(_with_student_dsa(data, 0.1, 0.1 + 1.5 * spread))  # ordered, within the spread
    assert weak["fig5_claim_rotational_sense"].value == 0.0
    assert weak["fig5_claim_sense_pairs_ordered"].value == 1.0
    no = claim(_with_student_dsa(data, 0.3, 0.1))
    assert no["fig5_claim_rotational_sense"].value == 0.0
    assert no["fig5_claim_sense_pairs_ordered"].value == 0.0
    assert no["fig5_dsa_student_circlecw_circleccw"].value == pytest.approx(0.1)


def test_overlap_claims_follow_the_data(data):
    mats = data.matrices.copy()
    chance = mats.attrs["chance_student"]
    low = mats["overlap_student"].copy(data=np.full((5, 5), 1.5 * chance))
    np.fill_diagonal(low.values, 1.0)
    mats["overlap_student"] = low
    nums = {n.id: n for n in fig5.numbers(fig5.Fig5Data(data.config, mats, data.boot))}
    assert nums["fig5_overlap_student_over_chance"].value == pytest.approx(1.5)
    assert nums["fig5_claim_student_overlap_under_2x_chance"].value == 1.0
    mats["overlap_student"] = low.copy(data=np.where(np.eye(5, dtype=bool), 1.0, 2.5 * chance))
    nums = {n.id: n for n in fig5.numbers(fig5.Fig5Data(data.config, mats, data.boot))}
    assert nums["fig5_claim_student_overlap_under_2x_chance"].value == 0.0


def test_bootstrap_is_seeded_and_resamples(inputs, config):
    states = analysis.select_states(inputs[1], "student", config)
    a = analysis.bootstrap_sense(states, config.m_student, config)
    b = analysis.bootstrap_sense(states, config.m_student, config)
    xr.testing.assert_identical(a, b)
    assert a["pairs"].shape == (config.n_boot, 4)
    assert a["pairs"].std("bootstrap").min() > 0  # the resamples differ
    c = analysis.bootstrap_sense(states, config.m_student, replace(config, boot_seed=1))
    assert not np.allclose(a["pairs"], c["pairs"])


def test_without_dsa_metric_its_matrices_are_nan(data):
    d = fig5.attach_dsa_metric(data, None, "not used")
    for network in NETWORKS:
        assert bool(np.isnan(d.matrices[f"dsa_metric_{network}"]).all())
    assert d.matrices.attrs["dsa_metric_status"] == "not used"
    assert "fig5_dsa_student_offdiag_dsa_metric" not in {n.id for n in fig5.numbers(d)}


def test_sensitivity_baseline_row_is_the_figure(data, inputs, config):
    row = sens.sensitivity(*inputs, config, sens.VARIANTS[:1])[0]
    for network in NETWORKS:
        assert row[f"dsa_{network}"] == pytest.approx(
            analysis.offdiag_mean(data.matrices[f"dsa_{network}"]), abs=1e-9)
        assert row[f"overlap_{network}"] == pytest.approx(
            analysis.offdiag_mean(data.matrices[f"overlap_{network}"]), abs=1e-12)
    md = sens.sensitivity_markdown([row])
    assert md.count("\n") == 2 and "baseline" in md
    json.dumps(row)  # plain numbers, for the --sensitivity JSON
