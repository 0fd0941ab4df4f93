"""Training the CABRA student on teacher demonstrations: progress bar, atomic checkpoints, exact
``--resume``, a non-finite guard, periodic held-out evaluation with the Figure 4 quantities.

The demonstrations (training: the 16 training directions; held-out: the 32 test directions; every
delay) are recorded once from the teacher and stored in ``out_dir/demonstrations.pt``, so a
resumed run reads the same data even if the teacher checkpoint has moved on. Iteration ``i``
draws its delay, its trials and its Gumbel noise from seeds derived from ``(seed, i)``, as the
teacher's loop does; the model and Adam state are in the checkpoint, so a resumed run continues
exactly as the uninterrupted one.

History (``checkpoint.pt["history"]``, shipped as ``history.json``)::

    train: every ``log_every`` iterations, the mean of each weighted loss part, the hand L1 (m) and
           the code entropy (nats per trial and segment; log 5 when the codes are undecided)
    eval:  every ``eval_every``, held-out hand L1 per task, mean, worst, natural code pairs, and
           the effective ranks of Figure 4B (core manifold, per adapter, union; bootstrap mean, se)

Weight snapshots (``out_dir/snapshots/iter_XXXXXX.safetensors``) are kept every ``snapshot_every``.
"""
from __future__ import annotations

import dataclasses
import io
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from tqdm.auto import tqdm

from cabra_models.checkpoint import CheckpointError, atomic_write_bytes, load_checkpoint, load_weights, save_checkpoint
from cabra_models.rollout import Demonstrations, record_demonstrations
from cabra_models.student import (Student, StudentBatch, StudentConfig, _by_delay, adapter_ranks,
                                  batch_from_demonstrations, evaluate_student)
from cabra_models.tasks import DELAYS, FULL_TASKS, direction_grid
from cabra_models.train import NonFiniteLoss, TrainConfig, _iteration_seed

__all__ = ["StudentTrainConfig", "load_demonstrations", "load_student_checkpoint", "record_student_data",
           "train_student"]

log = logging.getLogger(__name__)
KIND = "student"


@dataclass
class StudentTrainConfig(TrainConfig):
    """The student's schedule (Adam, batch 32, clip 1.0, no weight decay): lr holds for
    ``warm_iterations`` then follows a cosine to ``lr_final``. The paper: 30,000 iterations at 1e-4."""

    iterations: int = 6000
    lr: float = 1e-3
    lr_final: float = 1e-4
    warm_iterations: int = 2000
    eval_every: int = 250  # 0: never
    checkpoint_every: int = 50
    snapshot_every: int = 2000  # 0: no weight snapshots
    log_every: int = 50  # training-loss rows in the history
    rank_time_stride: int = 10  # Figure 4B ranks: every 10th step of (at most 160) held-out rollouts
    demo_repeats: int = 1  # training demonstrations per direction
    demo_noise: bool = False  # teacher noise in the training demonstrations
    demo_seed: int = 0


# ---------------------------------------------------------------------- data
def record_student_data(teacher, *, repeats: int = 1, noise: bool = False, seed: int = 0,
                        delays=DELAYS, tasks=FULL_TASKS) -> dict[str, dict]:
    """Training (16 training directions) and held-out (32 test directions, noise-free) demonstrations.

    Example
    -------
    >>> from cabra_models.teacher import Teacher, TeacherConfig
    >>> data = record_student_data(Teacher(TeacherConfig(n_hidden=8)), tasks=["FullReach"], delays=[25])
    >>> data["train"]["FullReach", 25].obs.shape[0], data["heldout"]["FullReach", 25].obs.shape[0]
    (16, 32)
    """
    train = record_demonstrations(teacher, tasks=tasks, delays=delays, repeats=repeats, noise=noise, seed=seed)
    heldout = record_demonstrations(teacher, tasks=tasks, delays=delays, directions=direction_grid("test"),
                                    noise=False, seed=seed + 1)
    return {"train": train, "heldout": heldout}


def _save_demonstrations(path: Path, data: Mapping[str, Mapping]) -> None:
    payload = {split: [dataclasses.asdict(d) for d in demos.values()] for split, demos in data.items()}
    buf = io.BytesIO()
    torch.save({"format": 1, "kind": "student-demonstrations", **payload}, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_demonstrations(path: str | Path) -> dict[str, dict]:
    """Read ``demonstrations.pt`` of a student run: ``{"train": {...}, "heldout": {...}}``."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(f"demonstrations {path} cannot be read ({err})") from err
    if payload.get("kind") != "student-demonstrations":
        raise CheckpointError(f"{path} does not hold student demonstrations")
    return {split: {(d["task"], d["delay_steps"]): Demonstrations(**d) for d in payload[split]}
            for split in ("train", "heldout")}


class _Sampler:
    """Batches of one delay, trials of every task, drawn from a per-iteration seed."""

    def __init__(self, demos: Mapping):
        self.pools = {D: batch_from_demonstrations(group) for D, group in _by_delay(demos).items()}
        self.delays = sorted(self.pools)

    def __call__(self, seed: int, batch_size: int) -> StudentBatch:
        rng = np.random.default_rng(seed)
        pool = self.pools[self.delays[rng.integers(len(self.delays))]]
        n = pool.obs.shape[0]
        idx = torch.as_tensor(rng.choice(n, batch_size, replace=n < batch_size), dtype=torch.long)
        return StudentBatch(**{f.name: getattr(pool, f.name).index_select(0, idx)
                               for f in dataclasses.fields(StudentBatch)})


def _evaluate(student: Student, heldout: Mapping, cfg: StudentTrainConfig) -> dict:
    ev = evaluate_student(student, heldout, record=True)
    rollouts = ev.pop("rollouts")
    ev["ranks"] = adapter_ranks(student, rollouts, time_stride=cfg.rank_time_stride) \
        if student.config.use_adapters else {}
    ev["tasks"] = {k: {**v, "code_pair": list(v["code_pair"])} for k, v in ev["tasks"].items()}
    return ev


def train_student(out_dir: str | Path, teacher=None, model_config: StudentConfig | None = None,
                  train_config: StudentTrainConfig | None = None, *, data: Mapping | None = None,
                  resume: bool = False, progress: bool = True, stop_after: int | None = None) -> Student:
    """Train the student, checkpointing to ``out_dir/checkpoint.pt`` (the best held-out to ``best.pt``).

    Parameters
    ----------
    out_dir : path
        Run folder. With ``resume=True`` the run continues from its checkpoint and its stored
        demonstrations, to the result an uninterrupted run reaches.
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
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path, demo_path = out_dir / "checkpoint.pt", out_dir / "demonstrations.pt"
    history: dict[str, Any] = {"eval": [], "train": [], "snapshots": []}
    start, best = 0, math.inf
    if resume and ckpt_path.exists():
        payload = load_checkpoint(ckpt_path, kind=KIND)
        model_config = StudentConfig(**payload["config"])
        stored = StudentTrainConfig(**payload["train_config"])
        if train_config is not None and train_config != stored:
            changed = {k: v for k, v in dataclasses.asdict(train_config).items() if v != getattr(stored, k)}
            log.warning("resuming with a changed schedule %s: the run no longer equals an uninterrupted one",
                        changed)
            stored = train_config
        train_config = stored
        student = Student(model_config)
        student.load_state_dict(payload["model"])
        optimizer = torch.optim.Adam(student.parameters(), lr=train_config.lr)
        optimizer.load_state_dict(payload["optimizer"])
        start, history, best = payload["iteration"], payload["history"], payload["best"]
        data = load_demonstrations(demo_path)
        log.info("resuming %s at iteration %d", ckpt_path, start)
    else:
        model_config = model_config or StudentConfig()
        train_config = train_config or StudentTrainConfig()
        if data is None:
            if teacher is None:
                raise ValueError("a fresh student run needs a teacher (or data=) to record demonstrations from")
            data = record_student_data(teacher, repeats=train_config.demo_repeats, noise=train_config.demo_noise,
                                       seed=train_config.demo_seed)
        _save_demonstrations(demo_path, data)
        with torch.random.fork_rng():  # parameter initialisation only; the global state is left alone
            torch.manual_seed(train_config.seed)
            student = Student(model_config)
        demos = list(data["train"].values())  # every step of every training trial, whatever its length
        student.set_input_statistics(torch.cat([d.obs.reshape(-1, d.obs.shape[-1]) for d in demos])[None],
                                     torch.cat([d.excitation.reshape(-1, d.excitation.shape[-1]) for d in demos])[None])
        optimizer = torch.optim.Adam(student.parameters(), lr=train_config.lr)
    cfg = train_config
    torch.set_num_threads(cfg.threads)
    # saturated gates and sigmoids make float32 gradients subnormal, which the CPU handles tens of
    # times slower (seen with residual_form="accumulate"); flushing them to zero costs nothing else
    torch.set_flush_denormal(True)
    sample = _Sampler(data["train"])
    heldout = data["heldout"]

    def checkpoint(it: int, path: Path = ckpt_path) -> None:
        save_checkpoint(path, kind=KIND, config=model_config, model=student, optimizer=optimizer,
                        train_config=dataclasses.asdict(cfg), iteration=it, history=history, best=best)

    end = cfg.iterations if stop_after is None else min(cfg.iterations, start + stop_after)
    bar = tqdm(range(start, end), initial=start, total=cfg.iterations, disable=not progress,
               desc="student", dynamic_ncols=True)
    running: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    student.train()
    for it in bar:
        seed = _iteration_seed(cfg.seed, it)
        batch = sample(seed, cfg.batch_size)
        for group in optimizer.param_groups:
            group["lr"] = cfg.lr_at(it)
        try:
            enc, dec = student(batch, generator=torch.Generator().manual_seed(seed))
            loss, parts = student.loss(batch, enc, dec)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(student.parameters(), cfg.grad_clip).item()
            value = loss.item()
        except ValueError as err:  # the arm refuses non-finite excitations
            value, grad_norm, parts = math.nan, math.nan, {}
            log.error("%s", err)
        if not (math.isfinite(value) and math.isfinite(grad_norm)):
            raise NonFiniteLoss(f"iteration {it}: loss {value}, gradient norm {grad_norm}; "
                                f"the last good checkpoint {ckpt_path} is kept")
        optimizer.step()
        for k, v in {**parts, "loss": value, "grad_norm": grad_norm}.items():
            running.setdefault(k, []).append(v)
        done = it + 1
        if done % cfg.log_every == 0 or done == end:
            row = {k: float(np.mean(v)) for k, v in running.items()}
            history["train"].append({"iteration": done, **row, "lr": cfg.lr_at(it),
                                     "seconds": time.perf_counter() - t0})
            bar.set_postfix(l1=f"{row['hand_l1']:.4f}", loss=f"{row['loss']:.3f}", lr=f"{cfg.lr_at(it):.1e}")
            running = {}
        if cfg.eval_every and (done % cfg.eval_every == 0 or done == cfg.iterations):
            ev = _evaluate(student, heldout, cfg)
            history["eval"].append({"iteration": done, **ev})
            log.info("iteration %d: held-out hand L1 mean %.4f, worst %.4f; code pairs %s", done, ev["mean"],
                     ev["worst"], {k: tuple(v["code_pair"]) for k, v in ev["tasks"].items()})
            if ev["mean"] < best:
                best = ev["mean"]
                checkpoint(done, out_dir / "best.pt")
        if cfg.snapshot_every and done % cfg.snapshot_every == 0:
            from safetensors.torch import save_file

            snap = out_dir / "snapshots" / f"iter_{done:06d}.safetensors"
            snap.parent.mkdir(exist_ok=True)
            save_file({k: v.detach().contiguous() for k, v in student.state_dict().items()}, str(snap))
            if snap.name not in history["snapshots"]:
                history["snapshots"].append(snap.name)
        if done % cfg.checkpoint_every == 0 or done == end:
            checkpoint(done)
    bar.close()
    return student


def load_student_checkpoint(path: str | Path) -> Student:
    """Rebuild a student from a training checkpoint (``checkpoint.pt`` or ``best.pt``).

    Example
    -------
    >>> student = load_student_checkpoint("runs/student/best.pt")     # doctest: +SKIP
    """
    payload = load_checkpoint(path, kind=KIND)
    student = load_weights(Student(StudentConfig(**payload["config"])), payload["model"], path)
    student.eval()
    return student
