"""Training the CABRA student on teacher demonstrations, through :class:`~cabra_models.training.loop.Trainer`.

The demonstrations (training: the 16 training directions; held-out: the 32 test directions; every
delay) are recorded once from the teacher and stored in ``out_dir/demonstrations.pt``, so a
resumed run reads the same data even if the teacher checkpoint has moved on. Iteration ``i``
draws its delay, its trials and its Gumbel noise from the iteration's seed.

History (``checkpoint.pt["history"]``, shipped as ``history.json``)::

    train: every ``log_every`` iterations, the mean of each weighted loss part, the hand L1 (m) and
           the code entropy (nats per trial and segment; log 5 when the codes are undecided)
    eval:  every ``eval_every``, held-out hand L1 per task, mean, worst, natural code pairs, and
           the effective ranks of Figure 4B (core manifold, per adapter, union; bootstrap mean, se)

Weight snapshots (``out_dir/snapshots/iter_XXXXXX.safetensors``) are kept every ``snapshot_every``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import torch

from cabra_analysis.files import atomic_output
from cabra_models.experiments.evaluate import adapter_ranks, evaluate_student
from cabra_models.experiments.rollout import (
    batch_from_demonstrations,
    group_by_delay,
    record_student_data,
)
from cabra_models.networks.student import Student, StudentBatch, StudentConfig
from cabra_models.persistence.checkpoint import CheckpointError
from cabra_models.persistence.demonstrations import (
    load_demonstrations,
    save_demonstrations,
)
from cabra_models.persistence.run_lock import run_lock
from cabra_models.persistence.zoo import STUDENT_DIR, load_student, load_student_checkpoint
from cabra_models.runtime import rng_preserved, seeded
from cabra_models.training.loop import (
    JobBase,
    TrainConfig,
    Trainer,
    iteration_seed,
    resumed_configs,
)

__all__ = ["SHIPPED", "StudentTrainConfig", "train_student"]

KIND = "student"
#: ``init_from`` for the shipped student (``data/student``, wherever the package is installed): a
#: token rather than a path, so that a fine-tune's config, and its sweep folder, are one on every machine
SHIPPED = "shipped"
#: fields that student checkpoints written before the loops were one carried over from the teacher's
#: schedule, always at these values; they are dropped when such a checkpoint is read
_LEGACY_FIELDS = {"curriculum": 0.0, "task_weights": {}, "tasks_per_step": 1}


@dataclass
class StudentTrainConfig(TrainConfig):
    """The student's schedule (:class:`TrainConfig`: Adam, batch 32, clip 1.0) and its data.
    The paper: 30,000 iterations at 1e-4."""

    snapshot_every: int = 2000  # 0: no weight snapshots
    rank_time_stride: int = 10  # Figure 4B ranks: every 10th step of (at most 160) held-out rollouts
    demo_repeats: int = 1  # training demonstrations per direction
    demo_noise: bool = False  # teacher noise in the training demonstrations
    demo_seed: int = 0
    init_from: str | None = None  # start from these weights: a shipped student's folder, a training checkpoint or SHIPPED

    @classmethod
    def from_stored(cls, stored: dict) -> "StudentTrainConfig":
        """The config of a checkpoint, also one written before the teacher-only fields left it."""
        stored = dict(stored)
        for name, default in _LEGACY_FIELDS.items():
            if name in stored:
                value = stored.pop(name)
                if value != default:
                    raise CheckpointError(f"stored student schedule sets {name}={value!r}, which the student "
                                          f"never used; expected {default!r}")
        return cls(**stored)


class DemonstrationSampler:
    """Batches of one delay, trials of every task, drawn from a per-iteration seed."""

    def __init__(self, demos: Mapping):
        self.pools = {D: batch_from_demonstrations(group) for D, group in group_by_delay(demos).items()}
        self.delays = sorted(self.pools)

    def __call__(self, seed: int, batch_size: int) -> StudentBatch:
        rng = np.random.default_rng(seed)
        pool = self.pools[self.delays[rng.integers(len(self.delays))]]
        n = pool.obs.shape[0]
        idx = torch.as_tensor(rng.choice(n, batch_size, replace=n < batch_size), dtype=torch.long)
        return StudentBatch(**{f.name: getattr(pool, f.name).index_select(0, idx)
                               for f in dataclasses.fields(StudentBatch)})


# ---------------------------------------------------------------------- the job
class StudentJob(JobBase):
    """The student's part of the loop: build (with the demonstrations' input statistics), step
    (encoder, closed-loop decoder, every loss) and held-out evaluation with the Figure 4 ranks."""

    kind = KIND

    def __init__(self, model_config: StudentConfig, train_config: StudentTrainConfig, data: Mapping):
        self.model_config, self.train_config, self.data = model_config, train_config, data
        self.sample = DemonstrationSampler(data["train"])

    def extra_history(self) -> dict:
        return {"snapshots": []}

    def settings(self) -> dict:
        # saturated gates and sigmoids make float32 gradients subnormal, which the CPU handles tens of
        # times slower (seen with residual_form="accumulate"); flushing them to zero costs nothing else
        return {"threads": self.train_config.threads, "flush_denormal": True}

    def build(self, seed: int) -> Student:
        with seeded(seed):  # parameter initialisation only; the caller's generator is left alone
            student = Student(self.model_config)
        if self.train_config.init_from:  # fine-tuning: the weights (and input statistics) of another student
            init = self.train_config.init_from
            source = STUDENT_DIR if init == SHIPPED else Path(init)
            start = load_student(source) if source.is_dir() else load_student_checkpoint(source)
            try:
                student.load_state_dict(start.state_dict())
            except RuntimeError as err:
                raise ValueError(f"init_from {source}: its weights do not fit this model config ({err})") from err
            return student
        demos = list(self.data["train"].values())  # every step of every training trial, whatever its length
        student.set_input_statistics(torch.cat([d.obs.reshape(-1, d.obs.shape[-1]) for d in demos])[None],
                                     torch.cat([d.excitation.reshape(-1, d.excitation.shape[-1]) for d in demos])[None])
        return student

    def restore(self, payload: dict) -> Student:
        with rng_preserved():
            student = Student(self.model_config)
        student.load_state_dict(payload["model"])
        return student

    def step(self, student: Student, it: int, history: dict) -> dict[str, float]:
        seed = iteration_seed(self.train_config.seed, it)
        batch = self.sample(seed, self.train_config.batch_size)
        enc, dec = student(batch, generator=torch.Generator().manual_seed(seed))
        loss, parts = student.loss(batch, enc, dec)
        loss.backward()
        return {**parts, "loss": loss.item()}

    def evaluate(self, student: Student) -> dict:
        ev = evaluate_student(student, self.data["heldout"], record=True)
        rollouts = ev.pop("rollouts")
        ev["ranks"] = adapter_ranks(student, rollouts, time_stride=self.train_config.rank_time_stride) \
            if student.config.use_adapters else {}
        ev["tasks"] = {k: {**v, "code_pair": list(v["code_pair"])} for k, v in ev["tasks"].items()}
        return ev

    def describe_eval(self, ev: dict) -> str:
        pairs = {k: tuple(v["code_pair"]) for k, v in ev["tasks"].items()}
        return f"{super().describe_eval(ev)}; code pairs {pairs}"

    def postfix(self, row: dict, lr: float) -> dict:
        return {"l1": f"{row['hand_l1']:.4f}", "loss": f"{row['loss']:.3f}", "lr": f"{lr:.1e}"}

    def after_step(self, student: Student, done: int, history: dict, out_dir: Path) -> None:
        every = self.train_config.snapshot_every
        if every and done % every == 0:
            from safetensors.torch import save_file

            snap = out_dir / "snapshots" / f"iter_{done:06d}.safetensors"
            with atomic_output(snap) as tmp:
                save_file({k: v.detach().contiguous() for k, v in student.state_dict().items()}, str(tmp))
            if snap.name not in history["snapshots"]:
                history["snapshots"].append(snap.name)


def train_student(out_dir: str | Path, teacher=None, model_config: StudentConfig | None = None,
                  train_config: StudentTrainConfig | None = None, *, data: Mapping | None = None,
                  resume: bool = False, progress: bool = True, stop_after: int | None = None) -> Student:
    """Train the student, checkpointing to ``out_dir/checkpoint.pt`` (the best held-out to ``best.pt``).

    Parameters
    ----------
    out_dir : path
        Run folder. With ``resume=True`` the run continues from its checkpoint and its stored
        demonstrations, to the result an uninterrupted run reaches; a ``train_config`` given with
        ``resume`` replaces the stored schedule (with a warning); the model config stays as stored.
    teacher : Teacher, optional
        Records the demonstrations on a fresh run (not needed when ``data`` is given or on resume).
    data : dict, optional
        ``{"train": demos, "heldout": demos}`` as :func:`record_student_data` returns.
    stop_after : int, optional
        Stop (with a checkpoint) after this many iterations in this call.

    Example
    -------
    >>> student = train_student("runs/student", teacher, stop_after=100)      # doctest: +SKIP
    """
    out_dir = Path(out_dir)
    with run_lock(out_dir, "student training"):  # held from the demonstrations on
        ckpt, demo_path = out_dir / "checkpoint.pt", out_dir / "demonstrations.pt"
        if resume and ckpt.exists():
            model_config, train_config = resumed_configs(ckpt, KIND, StudentConfig, StudentTrainConfig, model_config,
                                                         train_config)
            data = load_demonstrations(demo_path)
        else:
            model_config = model_config or StudentConfig()
            train_config = train_config or StudentTrainConfig()
            if data is None:
                if teacher is None:
                    raise ValueError("a fresh student run needs a teacher (or data=) to record demonstrations from")
                data = record_student_data(teacher, repeats=train_config.demo_repeats, noise=train_config.demo_noise,
                                           seed=train_config.demo_seed)
            out_dir.mkdir(parents=True, exist_ok=True)
            save_demonstrations(demo_path, data)
        job = StudentJob(model_config, train_config, data)
        return Trainer(job, out_dir, progress=progress).run(resume=resume, stop_after=stop_after)


