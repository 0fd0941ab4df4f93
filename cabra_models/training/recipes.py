"""The training recipes the project ships: the headline student's, its ablations and its extra seeds.

The **headline recipe** (:data:`HEADLINE`) is the paper's configuration (every loss weight of its
appendix, DIAYN on) with the departures of :data:`DEPARTURES`, each kept for a measured reason,
on one schedule: 800 iterations at 1e-3, a cosine to 1e-4 at iteration 4,000, then 1e-4 to
iteration 6,750 (the shipped ``data/student`` is seed 0 of it; its extra seeds are
``data/student/seeds/seed<N>``). Every ablation is the headline recipe with a few model fields
and, where it says so, the schedule changed:

- ``no-diayn``: the paper's "No DIAYN" ablation, on the short schedule (:data:`SHORT_SCHEDULE`,
  1,800 iterations; the project's shipped student before the headline one);
- ``short-schedule``: the headline model on the short schedule (what 1,800 iterations give DIAYN on);
- ``no-diayn-no-exc``: no DIAYN and no excitation loss, short schedule;
- ``one-adapter``: K = 1, one code for both segments (no phase mask, no DIAYN, no KL_z), short schedule;
- ``no-adapters``: no adapter bank; the decoder loss may train the recurrence; no DIAYN, short schedule.

A **fine-tune** (:data:`FINE_TUNES`) starts from the shipped student's weights instead of a fresh
initialisation and trains a changed model on its own schedule:

- ``per-trial-kl``: the paper's per-trial KL_z to the uniform prior in place of the batch KL, 1,000
  iterations at a constant 1e-4, the last weights taken (no selection): the experiment that asks
  whether the batch KL is why each task keeps its own retraction code.

:func:`jobs` turns recipes and seeds into :class:`~cabra_models.training.sweep.Job` s for
:func:`~cabra_models.training.sweep.run_sweep`; ``tests/test_recipes.py`` holds every shipped model's
stored config against its recipe.

Example
-------
>>> sorted(ABLATIONS)
['no-adapters', 'no-diayn', 'no-diayn-no-exc', 'one-adapter', 'short-schedule']
>>> recipe("per-trial-kl")["model"]["kl_z_over"], recipe("per-trial-kl")["train"]["init_from"]
('trial', 'shipped')
>>> recipe("headline")["model"]["diayn"], recipe("no-diayn")["model"]["diayn"]
(1.0, 0.0)
>>> recipe("headline")["train"]["iterations"], recipe("no-diayn")["train"]["iterations"]
(6750, 1800)
>>> [j.seed for j in jobs(["headline"], seeds=[1, 2])]
[1, 2]
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from cabra_models.experiments.evaluate import evaluate_student
from cabra_models.experiments.rollout import record_student_data
from cabra_models.networks.student import StudentConfig
from cabra_models.persistence.demonstrations import (
    load_demonstrations,
    save_demonstrations,
)
from cabra_models.persistence.zoo import load_student_checkpoint, load_teacher
from cabra_models.training.student import SHIPPED, StudentTrainConfig, train_student
from cabra_models.training.sweep import Job

__all__ = ["ABLATIONS", "DEPARTURES", "FINE_TUNES", "HEADLINE", "SHIPPED", "SHORT_SCHEDULE", "jobs", "recipe", "recipe_names", "train_config", "train_student_job"]

#: where the headline recipe departs from the paper's student: field -> (ours, the paper's, the
#: measured reason). ``StudentConfig``'s defaults are the paper's but for ``normalize_inputs``
#: (on by default: the paper does not standardise), listed here too; the model card prints this table.
DEPARTURES: dict[str, tuple[object, object, str]] = {
    "normalize_inputs": (True, False, (
        "shown needed. The encoder's inputs differ in scale by orders of magnitude (muscle commands "
        "0.006-0.15, muscle velocities about 0.01): unstandardised, the task loss stayed at chance for "
        "500 iterations in every run and a task head on the encoder alone stayed at chance for 150; "
        "standardised by the training demonstrations' statistics the same head learned within 75 "
        "iterations (data/student_runs/standardised.json)")),
    "kl_z_over": ("batch", "trial", (
        "shown needed. The paper's per-trial KL_z to the uniform prior costs about 0.5 a segment for a "
        "decided code, more than the hand L1 repays: with the paper's weights the code logits stayed flat "
        "(KL_z at most 4e-3 nats after 100 iterations), a task's code pair varied across its trials "
        "(agreement 0.3-0.9) and held-out L1 was 0.0895 m at 2,300 iterations "
        "(data/student_runs/paper_config.json). The batch KL penalises only uneven use of the bank, so a "
        "one-to-one task-to-code map costs nothing")),
    "entropy_z": (0.1, 0.0, (
        "shown needed. With the batch KL, tau_z_grad 1 and standardised inputs but no entropy term the "
        "per-trial code entropy stayed at 1.59-1.61 of ln 5 = 1.61 nats (codes drawn almost uniformly), the "
        "DIAYN discriminator learned to name the drawn code and held-out L1 rose to 0.21 m at 500 "
        "iterations (data/student_runs/standardised.json); with it every shipped student decides 5 of 5 "
        "extension codes from iteration 250")),
    "tau_z_grad": (1.0, None, (
        "not shown needed: a softmax at temperature 1 for the codes' straight-through backward pass only "
        "(the forward samples unchanged), added against the sparse gradient of the tau_z = 0.1 softmax; "
        "alone with the batch KL it did not decide the codes in 550 iterations "
        "(data/student_runs/kl_batch_tau_grad_1.json). Kept because every shipped student trained with "
        "it; the headline recipe without it is the run that would settle it")),
    "schedule": ("6,750 iterations: 800 at 1e-3, cosine to 1e-4 at 4,000, then 1e-4", "30,000 at 1e-4", (
        "the paper's 30,000 iterations would take about 12 hours of a core here. 1e-3 for the first 800 "
        "iterations decides the codes early; on the short schedule's 1,800 iterations the DIAYN student "
        "tracks at 0.036 m (data/ablations/short-schedule), and the headline run was stopped at its first "
        "evaluation with every task under 1e-2 m (iteration 6,750; chosen on tracking, before any transfer "
        "or figure number was computed). The extra seeds train exactly that schedule, with no stopping rule")),
}

#: the headline recipe: model fields changed from the paper's (StudentConfig defaults), and the schedule
HEADLINE: dict[str, dict] = {
    "model": {"diayn": 1.0, "kl_z_over": "batch", "entropy_z": 0.1, "tau_z_grad": 1.0},
    "train": {"iterations": 6750, "anneal_iterations": 4000, "lr": 1e-3, "lr_final": 1e-4, "warm_iterations": 800,
              "snapshot_every": 1000, "threads": 1},
}

#: the schedule the ablations (and the project's first shipped student) trained on
SHORT_SCHEDULE: dict = {"iterations": 1800, "anneal_iterations": None}

#: ablation -> (model-config changes from the headline recipe, schedule changes)
ABLATIONS: dict[str, tuple[dict, dict]] = {
    "no-diayn": ({"diayn": 0.0}, SHORT_SCHEDULE),
    "short-schedule": ({}, SHORT_SCHEDULE),
    "no-diayn-no-exc": ({"diayn": 0.0, "excitation": 0.0}, SHORT_SCHEDULE),
    "one-adapter": ({"n_codes": 1, "phase_split": False, "diayn": 0.0, "beta_z": 0.0, "entropy_z": 0.0}, SHORT_SCHEDULE),
    "no-adapters": ({"use_adapters": False, "detach_recurrence": False, "diayn": 0.0}, SHORT_SCHEDULE),
}


#: fine-tune -> (model-config changes from the headline recipe, its schedule), from the shipped weights
FINE_TUNES: dict[str, tuple[dict, dict]] = {
    "per-trial-kl": ({"kl_z_over": "trial"},
                     {"iterations": 1000, "lr": 1e-4, "lr_final": 1e-4, "warm_iterations": 0,
                      "anneal_iterations": None, "snapshot_every": 250, "init_from": SHIPPED}),  # SHIPPED: data/student
}


def recipe_names() -> list[str]:
    """``"headline"``, every ablation's name and every fine-tune's."""
    return ["headline", *sorted(ABLATIONS), *sorted(FINE_TUNES)]


def recipe(name: str) -> dict:
    """``"headline"`` or an ablation's name -> ``{"model": StudentConfig fields, "train":
    StudentTrainConfig fields}``, complete (every field), the seed left to the job."""
    if name == "headline":
        model, train = {}, {}
    elif name in ABLATIONS:
        model, train = ABLATIONS[name]
    elif name in FINE_TUNES:
        model, train = FINE_TUNES[name]
    else:
        raise KeyError(f"unknown recipe {name!r}; expected one of {recipe_names()}")
    model_cfg = StudentConfig(**{**HEADLINE["model"], **model})
    train_cfg = dataclasses.asdict(StudentTrainConfig(**{**HEADLINE["train"], **train}))
    train_cfg.pop("seed")
    return {"model": dataclasses.asdict(model_cfg), "train": train_cfg}


def jobs(names, seeds=(0,)) -> list[Job]:
    """One training job per recipe and seed (:func:`train_student_job`)."""
    return [Job(name, "cabra_models.training.recipes:train_student_job", recipe(name), int(seed))
            for name in names for seed in seeds]


def train_config(config: dict, seed: int) -> StudentTrainConfig:
    """A job's schedule: ``config["train"]`` with ``seed``."""
    return StudentTrainConfig(**{**config.get("train", {}), "seed": seed})


def train_student_job(config: dict, seed: int, folder: Path) -> dict:
    """Train a student (``config["model"]``, ``config["train"]`` dicts of config fields; the
    shipped teacher's demonstrations) with ``seed`` in ``folder``, resuming its checkpoint, and
    return its final held-out evaluation: ``mean``, ``worst`` and ``hand_l1_<task>``."""
    train = train_config(config, seed)
    resume = (folder / "checkpoint.pt").exists()
    if resume and not (folder / "demonstrations.pt").exists():
        # a checkpoint kept without its 26 MB of demonstrations (committed to resume elsewhere): a
        # sweep job's are the shipped teacher's, recorded again bit for bit from the schedule's seeds
        save_demonstrations(folder / "demonstrations.pt",
                            record_student_data(load_teacher(), repeats=train.demo_repeats, noise=train.demo_noise,
                                                seed=train.demo_seed))
    train_student(folder, None if resume else load_teacher(), StudentConfig(**config.get("model", {})), train,
                  resume=resume, progress=False)
    ev = evaluate_student(load_student_checkpoint(folder / "checkpoint.pt"),
                          load_demonstrations(folder / "demonstrations.pt")["heldout"])
    return {"mean": ev["mean"], "worst": ev["worst"],
            **{f"hand_l1_{t}": v["hand_l1"] for t, v in ev["tasks"].items()}}
