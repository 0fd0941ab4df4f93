"""Every shipped student was trained by its recipe in ``cabra_models.training.recipes``: the stored model
config equals the recipe's, and the recipe's schedule gives the learning rate the run logged."""
import json
import math

import pytest

from cabra_models.networks.student import StudentConfig
from cabra_models.persistence.zoo import ABLATIONS_DIR, STUDENT_DIR, student_seeds
from cabra_models.training.recipes import (
    ABLATIONS,
    DEPARTURES,
    FINE_TUNES,
    HEADLINE,
    recipe,
    recipe_names,
    train_config,
)
from cabra_models.training.student import StudentTrainConfig

SHIPPED = {"headline": STUDENT_DIR, **{name: ABLATIONS_DIR / name for name in ABLATIONS}}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_a_shipped_student_has_its_recipes_model_and_learning_rates(name):
    info = json.loads((SHIPPED[name] / "config.json").read_text())
    history = json.loads((SHIPPED[name] / "history.json").read_text())
    want = recipe(name)
    assert info["config"] == want["model"]
    schedule = StudentTrainConfig(**want["train"])
    rows = history["train"]
    assert rows and rows[-1]["iteration"] == info["iteration"] <= schedule.iterations
    for row in rows:  # a row logs the rate of its last iteration
        assert math.isclose(row["lr"], schedule.lr_at(row["iteration"] - 1), rel_tol=1e-9), (name, row["iteration"])
    stored = info["train_config"]
    for field in ("batch_size", "grad_clip", "eval_every", "log_every", "demo_repeats", "demo_noise", "demo_seed"):
        assert stored[field] == want["train"][field], field


def test_the_extra_seeds_share_the_recipe_of_their_student():
    for folder in (STUDENT_DIR, ABLATIONS_DIR / "no-diayn"):
        configs = [json.loads((f / "config.json").read_text())["config"] for f in student_seeds(folder).values()]
        assert all(c == configs[0] for c in configs)


def test_the_departures_are_the_headline_recipes_changes_from_the_paper():
    paper = StudentConfig(normalize_inputs=False)
    ours = StudentConfig(**recipe("headline")["model"])
    changed = {f for f in vars(ours) if getattr(ours, f) != getattr(paper, f)}
    assert changed == set(DEPARTURES) - {"schedule"}
    assert set(HEADLINE["model"]) - {"diayn"} <= set(DEPARTURES)


def test_an_unknown_recipe_is_refused_with_the_known_ones():
    with pytest.raises(KeyError, match="headline"):
        recipe("no-such-recipe")
    assert recipe_names()[0] == "headline"


def test_a_fine_tune_starts_from_the_shipped_students_weights_wherever_the_package_lives():
    """``per-trial-kl`` is the headline model with the paper's per-trial KL, on a constant 1e-4, and
    begins at the shipped weights; its config names them by a token, so its sweep folder is the
    same on every machine."""
    import torch

    from cabra_models.persistence.zoo import load_student
    from cabra_models.training.student import StudentJob

    want = recipe("per-trial-kl")
    headline = recipe("headline")
    assert {k for k in want["model"] if want["model"][k] != headline["model"][k]} == {"kl_z_over"}
    assert want["model"]["kl_z_over"] == "trial" and set(FINE_TUNES) <= set(recipe_names())
    schedule = train_config(want, seed=0)
    assert schedule.init_from == want["train"]["init_from"] == "shipped"  # StudentJob reads it as data/student
    assert {schedule.lr_at(i) for i in (0, 500, schedule.iterations - 1)} == {1e-4}
    start = StudentJob(StudentConfig(**want["model"]), schedule, {"train": {}}).build(seed=3)
    for (name, a), b in zip(load_student(STUDENT_DIR).state_dict().items(), start.state_dict().values()):
        assert torch.equal(a, b), name
    assert train_config(headline, seed=1).init_from is None
