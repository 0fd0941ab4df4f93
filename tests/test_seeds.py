"""Extra training seeds: finding the shipped ones, their numbers, and the spread in the report."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cabra_models.persistence.zoo import STUDENT_DIR, student_seeds
from figures import seeds_spread
from figures.numbers import Number, build_report, to_markdown
from tests.stand_ins import seeds_values


def _fake_seed(folder, seed):
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"train_config": {"seed": seed}}))
    (folder / "manifest.json").write_text("{}")


def test_student_seeds_finds_the_shipped_folders_and_checks_their_names(tmp_path):
    assert student_seeds() == {**{0: STUDENT_DIR}, **student_seeds()}  # the shipped student is seed 0
    _fake_seed(tmp_path / "alone", 0)
    assert student_seeds(tmp_path / "alone") == {0: tmp_path / "alone"}
    ok = tmp_path / "ok"
    _fake_seed(ok, 0)
    _fake_seed(ok / "seeds" / "seed2", 2)
    _fake_seed(ok / "seeds" / "seed1", 1)
    (ok / "seeds" / "seed5").mkdir()  # no manifest: not a shipped model
    assert student_seeds(ok) == {0: ok, 1: ok / "seeds" / "seed1", 2: ok / "seeds" / "seed2"}
    _fake_seed(tmp_path / "wrong", 0)
    _fake_seed(tmp_path / "wrong" / "seeds" / "seed3", 4)
    with pytest.raises(ValueError, match="seed3 but its config.json was trained with seed 4"):
        student_seeds(tmp_path / "wrong")
    _fake_seed(tmp_path / "twice", 0)
    _fake_seed(tmp_path / "twice" / "seeds" / "seed0", 0)
    with pytest.raises(ValueError, match="seed 0 is shipped twice"):
        student_seeds(tmp_path / "twice")


def test_the_spread_goes_into_the_row_of_its_number():
    paper = [{"id": "p", "figure": "fig5", "section": "§4", "what": "w", "value": 0.5, "unit": "u"}]
    ours = [Number("fig5_x", "fig5", "x", 0.2, "u", paper_id="p"), Number("fig5_y", "fig5", "y", 1.0, "u"),
            Number.spread("fig5_x", "seeds", [0.2, 0.3, 0.4]), Number.spread("fig9_z", "seeds", [1.0, 3.0])]
    rows = {r["id"]: r for r in build_report(ours, paper, status={"fig5": "rendered"})}
    assert set(rows) == {"p", "fig5_y", "fig9_z"}  # no row of its own for a spread whose number is there
    assert rows["p"]["ours"] == 0.2 and rows["p"]["seeds"] == [0.2, 0.3, 0.4]
    assert rows["p"]["seeds_mean"] == pytest.approx(0.3) and rows["p"]["seeds_sd"] == pytest.approx(0.1)
    assert rows["p"]["seeds_n"] == 3 and rows["fig5_y"]["seeds_n"] == 1
    assert rows["fig9_z"]["status"] == "seed spread only" and rows["fig9_z"]["seeds_sd"] == pytest.approx(math.sqrt(2))
    md = to_markdown(list(rows.values()))
    assert "| 0.2 | 0.3 ± 0.1 (n=3) | 0.5 |" in md
    one = build_report([Number.spread("fig5_y", "seeds", [1.0]), ours[1]], [], status={})
    assert one[0]["seeds_n"] == 1 and "—" in to_markdown(one)  # one seed: no spread to print
    with pytest.raises(ValueError, match="at least one value"):
        Number.spread("a", "seeds", [])


def test_the_shipped_seed_transfer_numbers_are_the_figures_numbers(tmp_path):
    """Seed 0's transfer numbers come from the shipped results by the figures' own definitions."""
    from figures import fig6_transfer, figS1_butterfly

    mine = seeds_spread._transfer_numbers(0, 0)
    for mod in (fig6_transfer, figS1_butterfly):
        theirs = {n.id: n.value for n in mod.numbers(mod.prepare(cache_dir=tmp_path))}
        shared = set(mine) & set(theirs)
        assert len(shared) == 3  # student final, teacher final, ratio
        for key in shared:
            assert mine[key] == pytest.approx(theirs[key], rel=1e-6)  # float32 means (summarise) vs float64


def fake_numbers(figure, folder, cache_dir, refresh):
    """A stand-in for the figures' numbers of one training seed (module level: processes get it)."""
    seed = 0 if folder == STUDENT_DIR else int(folder.name[4:])
    return {h.id: 10.0 * seed + i for i, h in enumerate(seeds_spread.HEADLINES) if h.figure == figure}


def test_seed_values_gathers_each_seed_and_leaves_missing_transfer_nan(monkeypatch, tmp_path):
    monkeypatch.setattr(seeds_spread, "SEED_TRANSFER_FILE", tmp_path / "none.nc")
    _fake_seed(tmp_path / "seed1", 1)
    seeds = {0: STUDENT_DIR, 1: tmp_path / "seed1"}
    ds = seeds_spread.seed_values(seeds, cache_dir=None, compute=fake_numbers)
    assert ds["value"].dims == ("number", "seed") and ds["seed"].values.tolist() == [0, 1]
    v = ds["value"].sel(number="fig3_hand_l1_mean")
    assert v.values.tolist() == [0.0, 10.0]
    transfer = ds["value"].sel(number="fig6_twopetal_soft_student_final").values
    assert np.isfinite(transfer[0]) and np.isnan(transfer[1])  # seed 1 has no transfer results
    nums = {n.spread_of: n for n in seeds_spread.numbers(ds)}
    assert nums["fig3_hand_l1_mean"].values == (0.0, 10.0)
    assert nums["fig6_twopetal_soft_student_final"].n == 1
    # the same numbers when each seed's figures run in processes of their own
    assert seeds_spread.seed_values(seeds, cache_dir=None, compute=fake_numbers, jobs=2)["value"].equals(ds["value"])


def test_the_seeds_figure_draws_a_panel_per_headline():
    from matplotlib.figure import Figure

    data = seeds_values()
    fig = seeds_spread.draw(data)
    assert len(fig.axes) == len(seeds_spread.HEADLINES) + 1  # and the legend's
    assert fig.get_size_inches().round(1).tolist() == [7.2, 4.8]
    nums = seeds_spread.numbers(data)
    assert [n.spread_of for n in nums] == [h.id for h in seeds_spread.HEADLINES]
    assert all(n.figure == "seeds" and n.n == 3 for n in nums)
    ax = Figure().add_subplot()
    seeds_spread.panel_number(ax, data, seeds_spread.HEADLINES[0], 0.01)
    shipped = [line for line in ax.lines if line.get_marker() == "o" and line.get_color() == "k"]
    assert len(shipped) == 1 and ax.get_title().endswith("(n=3)")  # seed 0 filled black; 3 seeds
    assert any(line.get_linestyle() == "--" and line.get_ydata()[0] == 0.01 for line in ax.lines)  # the paper


def test_fig4_seed_curves_are_the_histories():
    from figures import fig4_linear

    data = fig4_linear.with_seed_curves(_fig4_stub(), {0: STUDENT_DIR})
    hist = json.loads((STUDENT_DIR / "history.json").read_text())
    assert data["seed_mean_l1"].sel(train_seed=0).values.tolist() == [e["mean"] for e in hist["eval"]]
    assert data["seed_rank_core"].sel(train_seed=0).values.tolist() == [e["ranks"]["core_mean"] for e in hist["eval"]]


def _fig4_stub():
    import xarray as xr

    hist = json.loads((STUDENT_DIR / "history.json").read_text())
    return xr.Dataset(coords={"iteration": [e["iteration"] for e in hist["eval"]]})


def test_transfer_command_takes_a_shipped_folder_and_a_label(tmp_path, capsys):
    from cabra_models import cli
    from cabra_models.experiments.transfer import load_transfer

    out = tmp_path / "seeds.nc"
    args = ["-q", "transfer", "--out", str(out), "--steps", "1", "--seeds", "1", "--networks", "student",
            "--targets", "two_petal", "--variants", "soft", "--student", str(STUDENT_DIR)]
    assert cli.main(args + ["--student-name", "seed0"]) == 0
    ds = load_transfer(out)
    assert ds.network.values.tolist() == ["seed0"] and "weights_hash_seed0" in ds.attrs
    with pytest.raises(SystemExit):
        cli.main(args + ["--student-name", "teacher"])
    assert "--student-name must be" in capsys.readouterr().err
