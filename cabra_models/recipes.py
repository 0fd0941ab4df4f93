"""The training recipes the project ships: the student's, its ablations and its extra seeds.

Every recipe is the shipped student's (read from ``data/student/config.json``, so it cannot drift
from what shipped) with a few model fields changed; :func:`jobs` turns recipes and seeds into
:class:`~cabra_models.sweep.Job` s for :func:`~cabra_models.sweep.run_sweep`.

The ablations (paper Figures S2, S3; ``FIGURES.md`` defines the S3 ones):

- ``diayn``: the DIAYN loss on at the paper's weight (the shipped student is the paper's "No DIAYN");
- ``no-diayn-no-exc``: no DIAYN and no excitation loss;
- ``one-adapter``: K = 1, one code for both segments (no phase mask, no DIAYN, no KL_z);
- ``no-adapters``: no adapter bank; the decoder loss may train the recurrence;
- ``diayn-long``: ``diayn`` on a longer schedule (4,000 iterations: the same 800 at 1e-3, then a
  slower cosine to 1e-4), to see whether DIAYN's tracking reaches 1e-2 m with more training. The
  shipped ``data/ablations/diayn-long`` went on from this recipe's end at a constant 1e-4 and was
  stopped at its first evaluation with every task under 1e-2 m (iteration 6,750)::

      python -m cabra_models train-student --out <run> --resume --iterations 8000 --lr 1e-4 --lr-final 1e-4

Example
-------
>>> sorted(ABLATIONS)
['diayn', 'diayn-long', 'no-adapters', 'no-diayn-no-exc', 'one-adapter']
>>> recipe("no-adapters")["model"]["use_adapters"], recipe("shipped")["model"]["diayn"]
(False, 0.0)
>>> recipe("diayn-long")["train"]["iterations"], recipe("diayn")["train"]["iterations"]
(4000, 1800)
>>> [j.seed for j in jobs(["shipped"], seeds=[1, 2])]
[1, 2]
"""
from __future__ import annotations

import json

from cabra_models.shipped import STUDENT_DIR
from cabra_models.sweep import Job

__all__ = ["ABLATIONS", "SCHEDULES", "jobs", "recipe", "shipped_recipe"]

#: model-config changes from the shipped student's recipe
ABLATIONS: dict[str, dict] = {
    "diayn": {"diayn": 1.0},
    "no-diayn-no-exc": {"diayn": 0.0, "excitation": 0.0},
    "one-adapter": {"n_codes": 1, "phase_split": False, "diayn": 0.0, "beta_z": 0.0, "entropy_z": 0.0},
    "no-adapters": {"use_adapters": False, "detach_recurrence": False},
    "diayn-long": {"diayn": 1.0},
}

#: schedule changes (training-config fields) of the recipes that train longer or otherwise
SCHEDULES: dict[str, dict] = {
    "diayn-long": {"iterations": 4000},
}


def shipped_recipe() -> dict:
    """The shipped student's model config and schedule, as dicts (the seed is the job's)."""
    from cabra_models.training.student import StudentTrainConfig

    info = json.loads((STUDENT_DIR / "config.json").read_text())
    train = dict(vars(StudentTrainConfig.from_stored(info["train_config"])))
    train.pop("seed")
    return {"model": dict(info["config"]), "train": train}


def recipe(name: str) -> dict:
    """``"shipped"`` or an ablation's name -> {"model": ..., "train": ...}."""
    base = shipped_recipe()
    if name == "shipped":
        return base
    if name not in ABLATIONS:
        raise KeyError(f"unknown recipe {name!r}; expected 'shipped' or one of {sorted(ABLATIONS)}")
    return {"model": {**base["model"], **ABLATIONS[name]}, "train": {**base["train"], **SCHEDULES.get(name, {})}}


def jobs(names, seeds=(0,)) -> list[Job]:
    """One training job per recipe and seed (``cabra_models.sweep:train_student_job``)."""
    return [Job(name, "cabra_models.sweep:train_student_job", recipe(name), int(seed))
            for name in names for seed in seeds]
