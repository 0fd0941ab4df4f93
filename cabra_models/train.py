"""Training loops: progress bar, atomic checkpoints, exact ``--resume``, a non-finite guard.

Determinism without saved RNG state: iteration ``i`` draws its batch and its noise from seeds
derived from ``(seed, i)``, so a run resumed from the checkpoint of iteration ``k`` continues
exactly as the uninterrupted run would (the model and Adam state are in the checkpoint).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from cabra_models.checkpoint import load_checkpoint, load_weights, save_checkpoint
from cabra_models.tasks import TASK_NAMES, eval_batches, sample_training_batch, task_probabilities
from cabra_models.teacher import Teacher, TeacherConfig, hand_l1

__all__ = ["NonFiniteLoss", "TrainConfig", "evaluate_teacher", "parse_task_weights", "train_teacher"]

log = logging.getLogger(__name__)


class NonFiniteLoss(RuntimeError):
    """Training stopped because a loss or gradient turned NaN/inf; the last good checkpoint is kept."""


def parse_task_weights(text: str) -> dict[str, float]:
    """``"Figure8=1,Figure8Inv=1"`` -> ``{"Figure8": 1.0, "Figure8Inv": 1.0}``; ``"uniform"`` -> ``{}``.

    The command line's form of :attr:`TrainConfig.task_weights`; names are checked there.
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
class TrainConfig:
    """Optimisation schedule. The learning rate holds at ``lr`` for ``warm_iterations``, then
    follows a cosine to ``lr_final`` at ``iterations``."""

    iterations: int = 60_000
    lr: float = 1e-3
    lr_final: float = 5e-5
    warm_iterations: int = 10_000
    batch_size: int = 32
    grad_clip: float = 1.0
    seed: int = 0
    threads: int = 1
    eval_every: int = 1000  # 0: never evaluate
    #: 0 samples tasks uniformly; c in (0, 1] mixes in sampling in proportion to each task's last
    #: held-out hand L1: p_k = (1 - c) / 10 + c * L1_k / sum(L1)
    curriculum: float = 0.0
    #: fixed task sampling weights, {task: weight} (tasks left out get 0); {} samples uniformly.
    #: A phase on a few tasks only, e.g. {"Figure8": 1, "Figure8Inv": 1}; excludes ``curriculum``
    task_weights: dict[str, float] = field(default_factory=dict, metadata={"parse": parse_task_weights})
    #: batches (each one task, drawn independently) whose gradients add up in one optimizer step
    tasks_per_step: int = 1
    checkpoint_every: int = 100

    def __post_init__(self):
        if self.tasks_per_step < 1:
            raise ValueError(f"tasks_per_step must be at least 1, got {self.tasks_per_step}")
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

    def lr_at(self, it: int) -> float:
        if it < self.warm_iterations:
            return self.lr
        span = max(self.iterations - self.warm_iterations, 1)
        frac = min((it - self.warm_iterations) / span, 1.0)
        return self.lr_final + 0.5 * (self.lr - self.lr_final) * (1 + math.cos(math.pi * frac))


def _iteration_seed(seed: int, it: int, j: int = 0) -> int:
    """Seed of batch ``j`` of iteration ``it`` (``j = 0`` keeps the seeds of one-batch runs)."""
    key = [seed, it] if j == 0 else [seed, it, j]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


@torch.no_grad()
def evaluate_teacher(teacher: Teacher, tasks=TASK_NAMES, seed: int = 1234) -> dict[str, dict[str, float]]:
    """Hand L1 (m) per task on the held-out conditions (10 test speeds x 32 directions, random
    delay per batch, no noise): over the whole trial, and over the movement + hold epochs."""
    results: dict[str, dict[str, float]] = {}
    for task in tasks:
        whole, moving = [], []
        rng = np.random.default_rng([seed, TASK_NAMES.index(task)])  # each task's delays on its own
        for batch in eval_batches([task], seed=rng):
            out = teacher.rollout(batch, noise=False)
            err = (out.hand - batch.target).abs().sum(-1)  # (B, L+1)
            whole.append(err.mean().item())
            moving.append(err[:, batch.go_step + 1:].mean().item())  # samples after step go_step
        results[task] = {"whole": float(np.mean(whole)), "movement_hold": float(np.mean(moving))}
    return results


def _task_weights(cfg: TrainConfig, history: dict[str, Any]) -> list[float] | None:
    """Task sampling weights: the fixed ``task_weights``, else the curriculum's from the last held-out
    evaluation (None: uniform)."""
    if cfg.task_weights:
        return [float(cfg.task_weights.get(t, 0.0)) for t in TASK_NAMES]
    if cfg.curriculum <= 0 or not history["eval"]:
        return None
    err = np.array([history["eval"][-1]["tasks"][t]["whole"] for t in TASK_NAMES])
    return list((1 - cfg.curriculum) / len(err) + cfg.curriculum * err / err.sum())


def _summary(ev: dict[str, dict[str, float]]) -> dict[str, float]:
    vals = [v["whole"] for v in ev.values()]
    return {"mean": float(np.mean(vals)), "worst": float(np.max(vals))}


def train_teacher(out_dir: str | Path, model_config: TeacherConfig | None = None,
                  train_config: TrainConfig | None = None, *, resume: bool = False,
                  progress: bool = True, stop_after: int | None = None) -> Teacher:
    """Train the teacher, checkpointing to ``out_dir/checkpoint.pt`` (and the best to ``best.pt``).

    Parameters
    ----------
    out_dir : path
        Run folder. With ``resume=True`` the run continues from its checkpoint, to the same result
        an uninterrupted run reaches; a ``train_config`` given with ``resume`` replaces the stored
        schedule (to lengthen or shorten a run), with a warning.
    stop_after : int, optional
        Stop (with a checkpoint) after this many iterations in this call; for tests and sessions.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / "checkpoint.pt"
    history: dict[str, Any] = {"eval": [], "train": []}
    start, best = 0, math.inf
    if resume and ckpt_path.exists():
        payload = load_checkpoint(ckpt_path, kind="teacher")
        model_config = TeacherConfig(**payload["config"])
        stored = TrainConfig(**payload["train_config"])
        if train_config is not None and train_config != stored:
            changed = {k: v for k, v in dataclasses.asdict(train_config).items()
                       if v != getattr(stored, k)}
            log.warning("resuming with a changed schedule %s: the run no longer equals an uninterrupted one",
                        changed)
            stored = train_config
        train_config = stored
        teacher = Teacher(model_config)
        teacher.load_state_dict(payload["model"])
        optimizer = torch.optim.Adam(teacher.parameters(), lr=train_config.lr)
        optimizer.load_state_dict(payload["optimizer"])
        start, history, best = payload["iteration"], payload["history"], payload["best"]
        log.info("resuming %s at iteration %d", ckpt_path, start)
    else:
        model_config = model_config or TeacherConfig()
        train_config = train_config or TrainConfig()
        torch.manual_seed(train_config.seed)  # parameter initialisation only
        teacher = Teacher(model_config)
        optimizer = torch.optim.Adam(teacher.parameters(), lr=train_config.lr)
    cfg = train_config
    torch.set_num_threads(cfg.threads)

    def checkpoint(it: int, path: Path = ckpt_path) -> None:
        save_checkpoint(path, kind="teacher", config=model_config, model=teacher, optimizer=optimizer,
                        train_config=dataclasses.asdict(cfg), iteration=it, history=history, best=best)

    end = cfg.iterations if stop_after is None else min(cfg.iterations, start + stop_after)
    bar = tqdm(range(start, end), initial=start, total=cfg.iterations, disable=not progress,
               desc="teacher", dynamic_ncols=True)
    running, t0 = [], time.perf_counter()
    for it in bar:
        seeds = [_iteration_seed(cfg.seed, it, j) for j in range(cfg.tasks_per_step)]
        weights = _task_weights(cfg, history)
        batches = [sample_training_batch(s, batch_size=cfg.batch_size, task_weights=weights) for s in seeds]
        for group in optimizer.param_groups:
            group["lr"] = cfg.lr_at(it)
        optimizer.zero_grad(set_to_none=True)
        value, hand = 0.0, 0.0
        try:
            for seed, batch in zip(seeds, batches):  # gradients of the step's batches add up
                out = teacher.rollout(batch, generator=torch.Generator().manual_seed(seed))
                loss, parts = teacher.loss(out, batch.target)
                (loss / len(batches)).backward()
                value += loss.item() / len(batches)
                hand += parts["hand_l1"] / len(batches)
            grad_norm = torch.nn.utils.clip_grad_norm_(teacher.parameters(), cfg.grad_clip).item()
        except ValueError as err:  # the arm refuses non-finite excitations
            value, grad_norm = math.nan, math.nan
            log.error("%s", err)
        if not (math.isfinite(value) and math.isfinite(grad_norm)):
            raise NonFiniteLoss(f"iteration {it}: loss {value}, gradient norm {grad_norm} "
                                f"({', '.join(b.task for b in batches)}); the last good checkpoint {ckpt_path} is kept")
        optimizer.step()
        running.append(hand)
        done = it + 1
        if done % 100 == 0:
            history["train"].append({"iteration": done, "hand_l1": float(np.mean(running)),
                                     "lr": cfg.lr_at(it), "seconds": time.perf_counter() - t0})
            bar.set_postfix(l1=f"{np.mean(running):.4f}", lr=f"{cfg.lr_at(it):.1e}")
            running = []
        if cfg.eval_every and (done % cfg.eval_every == 0 or done == cfg.iterations):
            ev = evaluate_teacher(teacher)
            summ = _summary(ev)
            history["eval"].append({"iteration": done, **summ, "tasks": ev})
            log.info("iteration %d: held-out hand L1 mean %.4f, worst %.4f", done, summ["mean"], summ["worst"])
            if summ["mean"] < best:
                best = summ["mean"]
                checkpoint(done, out_dir / "best.pt")
        if done % cfg.checkpoint_every == 0 or done == end:
            checkpoint(done)
    bar.close()
    return teacher


def load_teacher_checkpoint(path: str | Path) -> Teacher:
    """Rebuild a teacher from a training checkpoint."""
    payload = load_checkpoint(path, kind="teacher")
    return load_weights(Teacher(TeacherConfig(**payload["config"])), payload["model"], path)
