"""Shipping students in float16 (ablations, extra seeds) and loading them by name."""
from __future__ import annotations

import json

import pytest
import torch

from cabra_models.networks.student import StudentConfig
from cabra_models.persistence.zoo import ablation_names, load_ablation, load_student
from cabra_models.release.ship import FLOAT16_TOLERANCE, ship_student
from cabra_models.training.student import StudentTrainConfig, train_student
from tests.stand_ins import student_data as _data
from tests.stand_ins import student_demonstrations as _demos

TINY = StudentConfig(n_hidden=16, n_codes=4)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run")
    tc = StudentTrainConfig(iterations=3, batch_size=5, warm_iterations=1, eval_every=0, snapshot_every=0)
    train_student(folder, model_config=TINY, train_config=tc, data=_data(_demos()), progress=False)
    return folder


def test_float16_ship_records_both_evaluations_and_loads_as_float32(run, tmp_path):
    folder = ship_student(run / "checkpoint.pt", tmp_path / "ablations" / "tiny", half=True)
    info = json.loads((folder / "config.json").read_text())
    f16 = info["float16"]
    assert f16["shipped"] and f16["largest_shift_m"] <= FLOAT16_TOLERANCE  # so the weights are float16
    assert f16["largest_shift_m"] > 0  # the rounding does move the rollout, a little
    full = ship_student(run / "checkpoint.pt", tmp_path / "full")
    assert (folder / "weights.safetensors").stat().st_size < 0.6 * (full / "weights.safetensors").stat().st_size
    student = load_ablation("tiny", tmp_path / "ablations")
    assert all(p.dtype == torch.float32 for p in student.parameters())
    reference = load_student(full)
    for name, p in reference.state_dict().items():  # float16 rounding of the float32 weights
        torch.testing.assert_close(student.state_dict()[name], p.to(torch.float16).float(), rtol=0, atol=0)
    assert ablation_names(tmp_path / "ablations") == ["tiny"]
    with pytest.raises(KeyError, match="shipped: \\['tiny'\\]"):
        load_ablation("other", tmp_path / "ablations")


def _shipped_folders() -> list[str]:
    from cabra_models.persistence.zoo import DATA_DIR

    return sorted(p.parent.relative_to(DATA_DIR).as_posix() for p in DATA_DIR.glob("**/manifest.json"))


def test_every_model_is_found():
    assert {"teacher", "student", "ablations/no-diayn", "ablations/no-diayn/seeds/seed1"} <= set(_shipped_folders())


@pytest.mark.parametrize("folder", _shipped_folders())
def test_shipped_model_cards_are_what_the_folders_generate(folder):
    """The cards are written from the folders' own files; one that drifted would differ here."""
    from cabra_models.persistence.zoo import DATA_DIR
    from cabra_models.release.model_card import model_card

    card = (DATA_DIR / folder / "README.md").read_text()
    assert card == model_card(DATA_DIR / folder)
    manifest = json.loads((DATA_DIR / folder / "manifest.json").read_text())
    assert all(digest in card for digest in manifest["files"].values())


def test_ship_writes_a_model_card_with_the_recipe(run, tmp_path):
    folder = ship_student(run / "checkpoint.pt", tmp_path / "s")
    card = (folder / "README.md").read_text()
    assert "train-student --out runs/student --iterations 3" in card and "--model-n-hidden 16" in card
    assert "## Known limitations" in card and "## Checksums" in card
