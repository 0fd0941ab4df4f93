"""One training loop for every network: schedule, resume, non-finite guard, checkpoints, history.

The shape is minGPT's trainer: a :class:`TrainConfig` (the schedule), a *job* that knows its
model (build it, take one step, evaluate it), and a :class:`Trainer` that owns everything else.

Run folder (``out_dir``)::

    config.json     the model and training configs, readable (rewritten when a resume changes them)
    checkpoint.pt   model, Adam state, iteration, history, best: everything ``resume`` needs
    best.pt         the checkpoint with the best held-out mean so far

Determinism without saved RNG state: iteration ``i`` draws its batch and its noise from seeds
derived from ``(seed, i)`` (:func:`iteration_seed`), so a run resumed from the checkpoint of
iteration ``k`` continues exactly as the uninterrupted run would (the model, the Adam state and
the running means of the current log window are in the checkpoint).

A job implements::

    kind: str                                       "teacher", "student"
    build(seed) -> nn.Module                        a fresh model (parameter initialisation)
    restore(payload) -> nn.Module                   the model of a checkpoint
    step(model, it, history) -> dict[str, float]    forward, loss, backward for iteration ``it``
                                                    (the loop zeroes, clips and steps)
    evaluate(model) -> dict                         held-out evaluation, with a "mean" to rank by
    after_step(model, done, history, out_dir)       optional: snapshots and the like
    settings() -> dict                              torch settings for the run (threads, denormals)
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tqdm.auto import tqdm

from cabra_models import __version__
from cabra_models.persistence.checkpoint import (
    atomic_write_json,
    load_checkpoint,
    save_checkpoint,
)
from cabra_models.persistence.run_lock import run_lock
from cabra_models.plant.arm import NonFiniteExcitation
from cabra_models.runtime import check_fields, torch_settings

__all__ = ["NonFiniteLoss", "TrainConfig", "Trainer", "TrainingJob", "iteration_seed"]

log = logging.getLogger(__name__)


class NonFiniteLoss(RuntimeError):
    """Training stopped because a loss or gradient turned NaN/inf; the last good checkpoint is kept."""


@dataclass
class TrainConfig:
    """The schedule every training shares (Adam, no weight decay). The learning rate holds at
    ``lr`` for ``warm_iterations``, then follows a cosine to ``lr_final`` at ``anneal_iterations``
    (default: ``iterations``) and holds at ``lr_final`` from there to ``iterations``.

    Example
    -------
    >>> cfg = TrainConfig(iterations=6750, anneal_iterations=4000, warm_iterations=800)
    >>> cfg.lr_at(799), round(cfg.lr_at(2400), 6), cfg.lr_at(4000), cfg.lr_at(6749)
    (0.001, 0.00055, 0.0001, 0.0001)
    """

    iterations: int = 6000
    lr: float = 1e-3
    lr_final: float = 1e-4
    warm_iterations: int = 2000
    batch_size: int = 32
    grad_clip: float = 1.0
    seed: int = 0
    threads: int = 1
    eval_every: int = 250  # 0: never evaluate
    checkpoint_every: int = 50
    log_every: int = 50  # training rows in the history: the means of each step's values over the window
    anneal_iterations: int | None = None  # where the cosine reaches lr_final (None: at ``iterations``)

    def __post_init__(self):
        check_fields(self)
        for name in ("iterations", "batch_size", "threads", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("warm_iterations", "eval_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.anneal_iterations is not None and not self.warm_iterations <= self.anneal_iterations:
            raise ValueError(f"anneal_iterations must be at least warm_iterations ({self.warm_iterations}), "
                             f"got {self.anneal_iterations}")
        if not (self.lr > 0 and self.lr_final > 0 and self.grad_clip > 0):
            raise ValueError(f"lr, lr_final and grad_clip must be positive, got {self.lr}, {self.lr_final}, "
                             f"{self.grad_clip}")

    @classmethod
    def from_stored(cls, stored: dict) -> "TrainConfig":
        """The config as a checkpoint stores it (a dict of fields)."""
        return cls(**stored)

    def lr_at(self, it: int) -> float:
        """The learning rate of iteration ``it`` (0-based)."""
        if it < self.warm_iterations:
            return self.lr
        end = self.iterations if self.anneal_iterations is None else self.anneal_iterations
        span = max(end - self.warm_iterations, 1)
        frac = min((it - self.warm_iterations) / span, 1.0)
        return self.lr_final + 0.5 * (self.lr - self.lr_final) * (1 + math.cos(math.pi * frac))


def iteration_seed(seed: int, it: int, j: int = 0) -> int:
    """Seed of batch ``j`` of iteration ``it`` (``j = 0`` keeps the seeds of one-batch runs).

    Example
    -------
    >>> iteration_seed(0, 5) == iteration_seed(0, 5) != iteration_seed(0, 6)
    True
    """
    key = [seed, it] if j == 0 else [seed, it, j]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


class TrainingJob(Protocol):
    kind: str
    model_config: Any
    train_config: TrainConfig

    def build(self, seed: int) -> torch.nn.Module: ...
    def restore(self, payload: dict) -> torch.nn.Module: ...
    def step(self, model: torch.nn.Module, it: int, history: dict) -> dict[str, float]: ...
    def evaluate(self, model: torch.nn.Module) -> dict: ...


def changed_fields(new, old) -> dict[str, Any]:
    """The fields of dataclass ``new`` whose values differ from ``old``'s."""
    return {k: v for k, v in dataclasses.asdict(new).items() if v != getattr(old, k)}


def resumed_configs(checkpoint: Path, kind: str, model_cls, train_cls, model_config=None, train_config=None):
    """The (model, schedule) configs a resumed run continues with: the stored ones, the schedule
    replaced by ``train_config`` if given (with a warning: the run no longer equals an
    uninterrupted one). A run keeps its model: a different ``model_config`` is refused."""
    payload = load_checkpoint(checkpoint, kind=kind)
    stored_model, stored_train = model_cls(**payload["config"]), train_cls.from_stored(payload["train_config"])
    if model_config is not None and model_config != stored_model:
        raise ValueError(f"a resumed run keeps its model; {checkpoint} differs in "
                         f"{changed_fields(model_config, stored_model)}")
    if train_config is not None and train_config != stored_train:
        log.warning("resuming with a changed schedule %s: the run no longer equals an uninterrupted one",
                    changed_fields(train_config, stored_train))
    return stored_model, train_config or stored_train


class Trainer:
    """Runs a :class:`TrainingJob` in ``out_dir``: fresh, or resumed from its checkpoint.

    Parameters
    ----------
    job : TrainingJob
        The model-specific part. On resume, the job's configs are replaced by the stored ones
        (the caller passes a changed schedule through ``job.train_config`` on purpose, with
        ``schedule_changed=True``).
    out_dir : path
        The run folder.
    progress : bool
        A progress bar (tqdm) with the job's running values.
    """

    def __init__(self, job, out_dir: str | Path, *, progress: bool = True):
        self.job, self.out_dir, self.progress = job, Path(out_dir), progress
        self.ckpt_path = self.out_dir / "checkpoint.pt"

    # ------------------------------------------------------------------ state
    def _start(self, resume: bool):
        job = self.job
        if resume and self.ckpt_path.exists():
            payload = load_checkpoint(self.ckpt_path, kind=job.kind)
            model = job.restore(payload)
            optimizer = torch.optim.Adam(model.parameters(), lr=job.train_config.lr)
            optimizer.load_state_dict(payload["optimizer"])
            state = {"start": payload["iteration"], "history": payload["history"], "best": payload["best"],
                     "running": payload.get("running", {})}
            log.info("resuming %s at iteration %d", self.ckpt_path, state["start"])
        else:
            model = job.build(job.train_config.seed)
            optimizer = torch.optim.Adam(model.parameters(), lr=job.train_config.lr)
            state = {"start": 0, "history": {"eval": [], "train": [], **job.extra_history()}, "best": math.inf,
                     "running": {}}
        self._write_config()
        return model, optimizer, state

    def _write_config(self) -> None:
        job = self.job
        atomic_write_json(self.out_dir / "config.json", {
            "kind": job.kind, "cabra_version": __version__,
            "model": dataclasses.asdict(job.model_config), "train": dataclasses.asdict(job.train_config)})

    def _checkpoint(self, path: Path, model, optimizer, it: int, state: dict) -> None:
        save_checkpoint(path, kind=self.job.kind, config=self.job.model_config, model=model, optimizer=optimizer,
                        train_config=dataclasses.asdict(self.job.train_config), iteration=it,
                        history=state["history"], best=state["best"], running=state["running"])

    # ------------------------------------------------------------------ loop
    def run(self, *, resume: bool = False, stop_after: int | None = None) -> torch.nn.Module:
        """Train to ``train_config.iterations`` (or ``stop_after`` more iterations), checkpointing
        on the way; returns the model. A non-finite loss or gradient raises :class:`NonFiniteLoss`
        and leaves the last good checkpoint in place. The run folder is locked while it runs: a second
        process training into it is refused (:class:`~cabra_models.persistence.run_lock.RunInUse`)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with run_lock(self.out_dir, f"{self.job.kind} training"), torch_settings(**self.job.settings()):
            return self._run(resume, stop_after)

    def _run(self, resume: bool, stop_after: int | None) -> torch.nn.Module:
        job = self.job
        model, optimizer, state = self._start(resume)
        cfg = job.train_config
        history, running = state["history"], state["running"]
        start = state["start"]
        end = cfg.iterations if stop_after is None else min(cfg.iterations, start + stop_after)
        bar = tqdm(range(start, end), initial=start, total=cfg.iterations, disable=not self.progress,
                   desc=job.kind, dynamic_ncols=True)
        t0 = time.perf_counter()
        model.train()
        for it in bar:
            for group in optimizer.param_groups:
                group["lr"] = cfg.lr_at(it)
            optimizer.zero_grad(set_to_none=True)
            try:
                values = job.step(model, it, history)
                grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip).item()
            except NonFiniteExcitation as err:  # the arm refuses non-finite excitations
                values, grad_norm = {"loss": math.nan}, math.nan
                log.error("%s", err)
            if not (math.isfinite(values["loss"]) and math.isfinite(grad_norm)):
                raise NonFiniteLoss(f"iteration {it}: loss {values['loss']}, gradient norm {grad_norm} "
                                    f"{job.describe_step(it)}; the last good checkpoint {self.ckpt_path} is kept")
            optimizer.step()
            for k, v in {**values, "grad_norm": grad_norm}.items():
                running.setdefault(k, []).append(float(v))
            done = it + 1
            if done % cfg.log_every == 0 or done == cfg.iterations:
                row = {k: float(np.mean(v)) for k, v in running.items()}
                history["train"].append({"iteration": done, **row, "lr": cfg.lr_at(it),
                                         "seconds": time.perf_counter() - t0})
                bar.set_postfix(job.postfix(row, cfg.lr_at(it)))
                running.clear()
            if cfg.eval_every and (done % cfg.eval_every == 0 or done == cfg.iterations):
                ev = job.evaluate(model)
                history["eval"].append({"iteration": done, **ev})
                log.info("iteration %d: %s", done, job.describe_eval(ev))
                if ev["mean"] < state["best"]:
                    state["best"] = ev["mean"]
                    self._checkpoint(self.out_dir / "best.pt", model, optimizer, done, state)
                model.train()
            job.after_step(model, done, history, self.out_dir)
            if done % cfg.checkpoint_every == 0 or done == end:
                self._checkpoint(self.ckpt_path, model, optimizer, done, state)
        bar.close()
        return model


class JobBase:
    """Defaults of the optional parts of a :class:`TrainingJob`."""

    def extra_history(self) -> dict:
        return {}

    def settings(self) -> dict:
        return {"threads": self.train_config.threads}

    def after_step(self, model, done: int, history: dict, out_dir: Path) -> None:
        pass

    def describe_step(self, it: int) -> str:
        return ""

    def describe_eval(self, ev: dict) -> str:
        return f"held-out hand L1 mean {ev['mean']:.4f}, worst {ev['worst']:.4f}"

    def postfix(self, row: dict, lr: float) -> dict:
        return {"l1": f"{row['hand_l1']:.4f}", "lr": f"{lr:.1e}"}
