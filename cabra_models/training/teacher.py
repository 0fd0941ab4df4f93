"""Training the rule-conditioned teacher on the ten-task suite, through :class:`~cabra_models.training.loop.Trainer`.

Each iteration draws ``tasks_per_step`` one-task batches (task, delay, speed and directions from
the iteration's seed; tasks uniformly, by fixed ``task_weights``, or by the error-proportional
``curriculum``), runs them in closed loop with the teacher's training noise and adds their
gradients into one Adam step. Every ``eval_every`` iterations the held-out hand L1 per task
(:func:`~cabra_models.experiments.evaluate.evaluate_teacher`) goes into the history.

Example
-------
>>> import tempfile
>>> from cabra_models.networks.teacher import TeacherConfig
>>> cfg = TeacherTrainConfig(iterations=2, warm_iterations=0, batch_size=2, eval_every=0, log_every=1)
>>> teacher = train_teacher(tempfile.mkdtemp(), TeacherConfig(n_hidden=8), cfg, progress=False)
>>> teacher.config.n_hidden
8
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cabra_models.experiments.evaluate import evaluate_teacher, summarise_teacher
from cabra_models.networks.teacher import Teacher, TeacherConfig
from cabra_models.plant.tasks import (
    TASK_NAMES,
    sample_training_batch,
    task_probabilities,
)
from cabra_models.runtime import rng_preserved, seeded
from cabra_models.training.loop import (
    JobBase,
    TrainConfig,
    Trainer,
    iteration_seed,
    resumed_configs,
)

__all__ = ["TeacherTrainConfig", "parse_task_weights", "train_teacher"]

KIND = "teacher"


def parse_task_weights(text: str) -> dict[str, float]:
    """``"Figure8=1,Figure8Inv=1"`` -> ``{"Figure8": 1.0, "Figure8Inv": 1.0}``; ``"uniform"`` -> ``{}``.

    The command line's form of :attr:`TeacherTrainConfig.task_weights`; names are checked there.

    Example
    -------
    >>> parse_task_weights("Figure8=1,Figure8Inv=0.5")
    {'Figure8': 1.0, 'Figure8Inv': 0.5}
    """
    if text.strip().lower() in ("", "uniform"):
        return {}
    weights = {}
    for item in text.split(","):
        name, _, value = item.partition("=")  # no "=": value "" fails float()
        try:
            weights[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"task weights are TASK=WEIGHT pairs separated by commas (or 'uniform'), "
                             f"got {item!r} in {text!r}") from None
    return weights


@dataclass
class TeacherTrainConfig(TrainConfig):
    """The teacher's schedule: :class:`TrainConfig` plus how tasks are sampled."""

    iterations: int = 60_000
    lr: float = 1e-3
    lr_final: float = 5e-5
    warm_iterations: int = 10_000
    eval_every: int = 1000
    checkpoint_every: int = 100
    log_every: int = 100
    #: 0 samples tasks uniformly; c in (0, 1] mixes in sampling in proportion to each task's last
    #: held-out hand L1: p_k = (1 - c) / 10 + c * L1_k / sum(L1)
    curriculum: float = 0.0
    #: fixed task sampling weights, {task: weight} (tasks left out get 0); {} samples uniformly.
    #: A phase on a few tasks only, e.g. {"Figure8": 1, "Figure8Inv": 1}; excludes ``curriculum``
    task_weights: dict[str, float] = field(default_factory=dict, metadata={"parse": parse_task_weights})
    #: batches (each one task, drawn independently) whose gradients add up in one optimizer step
    tasks_per_step: int = 1

    def __post_init__(self):
        super().__post_init__()
        if self.tasks_per_step < 1:
            raise ValueError(f"tasks_per_step must be at least 1, got {self.tasks_per_step}")
        if not 0 <= self.curriculum <= 1:
            raise ValueError(f"curriculum must be in [0, 1], got {self.curriculum}")
        unknown = sorted(set(self.task_weights) - set(TASK_NAMES))
        if unknown:
            raise ValueError(f"task_weights names unknown task(s) {unknown}; the tasks are {list(TASK_NAMES)}")
        if self.task_weights:
            try:
                task_probabilities([self.task_weights.get(t, 0.0) for t in TASK_NAMES])
            except ValueError as err:
                raise ValueError(f"task_weights {self.task_weights}: {err}") from None
        if self.task_weights and self.curriculum > 0:
            raise ValueError(f"task_weights ({self.task_weights}) and curriculum ({self.curriculum}) both set "
                             f"the task sampling; give one")

    def task_weights_now(self, history: dict[str, Any]) -> list[float] | None:
        """Task sampling weights: the fixed ``task_weights``, else the curriculum's from the last
        held-out evaluation in ``history`` (None: uniform)."""
        if self.task_weights:
            return [float(self.task_weights.get(t, 0.0)) for t in TASK_NAMES]
        if self.curriculum <= 0 or not history["eval"]:
            return None
        err = np.array([history["eval"][-1]["tasks"][t]["whole"] for t in TASK_NAMES])
        return list((1 - self.curriculum) / len(err) + self.curriculum * err / err.sum())


class TeacherJob(JobBase):
    """The teacher's part of the loop: build, step (closed loop with noise, summed over the
    step's batches) and held-out evaluation."""

    kind = KIND

    def __init__(self, model_config: TeacherConfig, train_config: TeacherTrainConfig):
        self.model_config, self.train_config = model_config, train_config
        self._tasks: list[str] = []

    def build(self, seed: int) -> Teacher:
        with seeded(seed):  # parameter initialisation only; the caller's generator is left alone
            return Teacher(self.model_config)

    def restore(self, payload: dict) -> Teacher:
        with rng_preserved():
            teacher = Teacher(self.model_config)
        teacher.load_state_dict(payload["model"])
        return teacher

    def step(self, teacher: Teacher, it: int, history: dict) -> dict[str, float]:
        cfg = self.train_config
        seeds = [iteration_seed(cfg.seed, it, j) for j in range(cfg.tasks_per_step)]
        weights = cfg.task_weights_now(history)
        batches = [sample_training_batch(s, batch_size=cfg.batch_size, task_weights=weights) for s in seeds]
        self._tasks = [b.task for b in batches]
        value, hand = 0.0, 0.0
        for seed, batch in zip(seeds, batches):  # gradients of the step's batches add up
            out = teacher.rollout(batch, generator=torch.Generator().manual_seed(seed))
            loss, parts = teacher.loss(out, batch.target)
            (loss / len(batches)).backward()
            value += loss.item() / len(batches)
            hand += parts["hand_l1"] / len(batches)
        return {"loss": value, "hand_l1": hand}

    def describe_step(self, it: int) -> str:
        return f"({', '.join(self._tasks)})"

    def evaluate(self, teacher: Teacher) -> dict:
        ev = evaluate_teacher(teacher)
        return {**summarise_teacher(ev), "tasks": ev}


def train_teacher(out_dir: str | Path, model_config: TeacherConfig | None = None,
                  train_config: TeacherTrainConfig | None = None, *, resume: bool = False,
                  progress: bool = True, stop_after: int | None = None) -> Teacher:
    """Train the teacher, checkpointing to ``out_dir/checkpoint.pt`` (and the best to ``best.pt``).

    Parameters
    ----------
    out_dir : path
        Run folder. With ``resume=True`` the run continues from its checkpoint, to the same result
        an uninterrupted run reaches; a ``train_config`` given with ``resume`` replaces the stored
        schedule (to lengthen or shorten a run), with a warning. The model config is the stored one.
    stop_after : int, optional
        Stop (with a checkpoint) after this many iterations in this call (tests, or a run split over sittings).
    """
    ckpt = Path(out_dir) / "checkpoint.pt"
    if resume and ckpt.exists():
        model_config, train_config = resumed_configs(ckpt, KIND, TeacherConfig, TeacherTrainConfig, model_config,
                                                     train_config)
    job = TeacherJob(model_config or TeacherConfig(), train_config or TeacherTrainConfig())
    return Trainer(job, out_dir, progress=progress).run(resume=resume, stop_after=stop_after)


