"""Held-out evaluation of trained networks: hand L1 per task, natural and forced codes, ranks.

* :func:`evaluate_teacher`: the teacher's held-out hand L1 per task (10 test speeds x 32
  directions, random delay, no noise), over the whole trial and over the movement and hold;
* :func:`evaluate_student`: the student's held-out hand L1 to the teacher per task under its
  encoder's natural (argmax) codes and boundary, and which codes each task takes;
* :func:`forced_codes`: hand L1 under every forced (extension, retraction) code pair (Figure 3);
* :func:`adapter_ranks`: effective ranks of the core, per adapter and of their union (Figure 4B), as
  training records them (every adapter's Delta_k on every step);
* :func:`rollout_ranks`: the same ranks from student rollouts with each open choice explicit (state,
  epoch, centring, active steps only or all, the adapters averaged over).

Training calls the first two as its periodic evaluation; ``python -m cabra_models eval-teacher``
and ``eval-student`` print them for a checkpoint.
"""
from __future__ import annotations

from collections import Counter
from typing import Mapping

import numpy as np
import torch
from tqdm.auto import tqdm

from cabra_models.experiments.rollout import (
    batch_from_demonstrations,
    group_by_delay,
    record_heldout,
)
from cabra_models.networks.student import Student
from cabra_models.networks.teacher import Teacher
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.persistence.zoo import load_teacher
from cabra_models.plant.tasks import FULL_TASKS, TASK_NAMES, eval_batches

__all__ = ["EXT", "RET", "adapter_ranks", "evaluate_student", "evaluate_teacher", "forced_codes", "rollout_ranks",
           "shipped_task_blind_floor", "summarise_teacher", "task_blind_floor"]

EXT, RET = "ext", "ret"  # dimension names of the forced-code table


@torch.no_grad()
def evaluate_teacher(teacher: Teacher, tasks=TASK_NAMES, seed: int = 1234, *,
                     progress: bool = False) -> dict[str, dict[str, float]]:
    """Hand L1 (m) per task on the held-out conditions (10 test speeds x 32 directions, random
    delay per batch, no noise): over the whole trial, and over the movement + hold epochs.
    ``progress``: a progress bar over the tasks.

    Example
    -------
    >>> from cabra_models.networks.teacher import TeacherConfig
    >>> ev = evaluate_teacher(Teacher(TeacherConfig(n_hidden=8)), tasks=["HalfReach"])
    >>> sorted(ev["HalfReach"])
    ['movement_hold', 'whole']
    """
    results: dict[str, dict[str, float]] = {}
    for task in tqdm(tasks, desc="teacher evaluation", unit="task", disable=not progress, dynamic_ncols=True):
        whole, moving = [], []
        rng = np.random.default_rng([seed, TASK_NAMES.index(task)])  # each task's delays on its own
        for batch in eval_batches([task], seed=rng):
            out = teacher.rollout(batch, noise=False)
            err = (out.hand - batch.target).abs().sum(-1)  # (B, L+1)
            whole.append(err.mean().item())
            moving.append(err[:, batch.go_step + 1:].mean().item())  # samples after step go_step
        results[task] = {"whole": float(np.mean(whole)), "movement_hold": float(np.mean(moving))}
    return results


def summarise_teacher(ev: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Mean and worst whole-trial hand L1 over the tasks of an :func:`evaluate_teacher` result."""
    vals = [v["whole"] for v in ev.values()]
    return {"mean": float(np.mean(vals)), "worst": float(np.max(vals))}


@torch.no_grad()
def evaluate_student(student: Student, demos: Mapping, *, record: bool = False, progress: bool = False) -> dict:
    """Held-out hand L1 to the teacher per task, with the encoder's natural (argmax) codes and boundary.

    Parameters
    ----------
    demos : dict (task, delay) -> Demonstrations
        Held-out demonstrations (e.g. the 32 test directions at every delay).
    record : bool
        Also return the decoder's core states and codes (``"rollouts"``), for :func:`adapter_ranks`.
    progress : bool
        A progress bar over the delays.

    Returns
    -------
    dict with ``tasks`` (per task: ``hand_l1`` in m, the majority ``code_pair`` (ext, ret) and the
    fraction of trials that chose it, ``code_agreement``; the majority extension and retraction codes
    on their own, ``ext_code``/``ret_code``, with ``ext_agreement``/``ret_agreement``; the mean
    boundary step minus the midpoint), ``mean`` and ``worst`` hand L1, and ``distinct_ext_codes``
    (how many different majority extension codes the tasks use).

    Example
    -------
    >>> from cabra_models.experiments.rollout import record_demonstrations
    >>> from cabra_models.persistence.zoo import load_student, load_teacher
    >>> heldout = record_demonstrations(load_teacher(), tasks=["FullReach"], delays=[50], directions=[0.0, 2.0])
    >>> ev = evaluate_student(load_student(), heldout)
    >>> ev["tasks"]["FullReach"]["hand_l1"] < 0.01, ev["tasks"]["FullReach"]["code_pair"]
    (True, (2, 6))
    """
    was = student.training
    student.eval()
    err: dict[int, list] = {}
    pairs: dict[int, list] = {}
    shift: dict[int, list] = {}
    rollouts = []
    for D, group in tqdm(group_by_delay(demos).items(), desc="student evaluation", unit="delay",
                         disable=not progress, dynamic_ncols=True):
        batch = batch_from_demonstrations(group)
        enc = student.encode(batch.obs, batch.excitation, hard=True)
        dec = student.decode(batch.cues, enc.z, enc.sigma, record_core=record)
        e = (dec.hand - batch.hand).abs().sum(-1).mean(-1)  # (B,)
        codes = enc.z.argmax(-1)  # (B, M)
        bstep = enc.boundary.argmax(-1) - batch.midpoint  # (B,)
        for i, k in enumerate(batch.task_index.tolist()):
            err.setdefault(k, []).append(float(e[i]))
            pairs.setdefault(k, []).append(tuple(codes[i].tolist()))
            shift.setdefault(k, []).append(float(bstep[i]))
        if record:
            rollouts.append({"core": dec.core, "task_index": batch.task_index, "codes": codes,
                             "sigma": enc.sigma})
    student.train(was)
    tasks = {}
    for k in sorted(err):
        n = len(pairs[k])
        (pair, count), = Counter(pairs[k]).most_common(1)
        (ext, n_ext), = Counter(p[0] for p in pairs[k]).most_common(1)
        (ret, n_ret), = Counter(p[1] for p in pairs[k]).most_common(1)
        tasks[FULL_TASKS[k]] = {"hand_l1": float(np.mean(err[k])), "code_pair": pair, "code_agreement": count / n,
                                "ext_code": ext, "ext_agreement": n_ext / n, "ret_code": ret,
                                "ret_agreement": n_ret / n, "boundary_shift": float(np.mean(shift[k]))}
    l1 = [v["hand_l1"] for v in tasks.values()]
    out = {"tasks": tasks, "mean": float(np.mean(l1)), "worst": float(np.max(l1)),
           "distinct_ext_codes": len({v["ext_code"] for v in tasks.values()})}
    if record:
        out["rollouts"] = rollouts
    return out


def task_blind_floor(demos: Mapping) -> dict:
    """The held-out hand L1 of the best movement that ignores the task: for each (direction,
    delay) the per-sample median over the tasks of the teacher's hand paths (the L1-optimal common
    path), scored against each task as :func:`evaluate_student` scores a student.

    The student's decoder reads the cues (speed, go, visual target) and never the rule, so a
    student whose codes cannot tell the tasks apart (K = 1, no adapters) can at best make one
    movement per target: this is its floor. ``demos`` maps (task, delay) to
    :class:`~cabra_models.experiments.rollout.Demonstrations` over the same directions for every task.
    Returns ``tasks`` (task -> hand L1, m), ``mean`` and ``worst``.

    Example
    -------
    >>> from types import SimpleNamespace
    >>> demo = lambda y: SimpleNamespace(hand=torch.full((1, 3, 2), y))  # only .hand is read
    >>> floor = task_blind_floor({("A", 25): demo(0.0), ("B", 25): demo(0.0), ("C", 25): demo(0.3)})
    >>> {t: round(v, 3) for t, v in floor["tasks"].items()}, round(floor["worst"], 3)
    ({'A': 0.0, 'B': 0.0, 'C': 0.6}, 0.6)
    """
    tasks = list(dict.fromkeys(task for task, _ in demos))
    delays = sorted({delay for _, delay in demos})
    err: dict[str, list] = {t: [] for t in tasks}
    for delay in delays:
        missing = [t for t in tasks if (t, delay) not in demos]
        if missing:
            raise ValueError(f"task_blind_floor needs every task at every delay; delay {delay} lacks {missing}")
        hands = torch.stack([demos[t, delay].hand for t in tasks])  # (tasks, B, L + 1, 2)
        common = hands.median(0).values
        for t, h in zip(tasks, hands):
            err[t].append((h - common).abs().sum(-1).mean(-1))
    per_task = {t: float(torch.cat(v).mean()) for t, v in err.items()}
    return {"tasks": per_task, "mean": float(np.mean(list(per_task.values()))), "worst": max(per_task.values())}


def shipped_task_blind_floor() -> dict:
    """:func:`task_blind_floor` on the shipped teacher's held-out demonstrations, the students'
    held-out set (32 test directions x 3 delays, noise off; about 4 s)."""

    return task_blind_floor(record_heldout(load_teacher()))


@torch.no_grad()
def adapter_ranks(student: Student, rollouts: list[dict], *, time_stride: int = 10, max_trials: int = 160,
                  n_boot: int = 10, seed: int = 0, threshold: float = 0.95) -> dict[str, float]:
    """Effective ranks for the paper's Figure 4B from recorded closed-loop rollouts.

    From the decoder's core states h_t (every ``time_stride``-th step of at most ``max_trials``
    trials, evenly spaced over all tasks and delays, for the cost of the bootstrap): the
    core manifold's rank; each adapter's perturbation Delta_k(h_t) (averaged over adapters); the
    union of all adapters' perturbations (stacked as samples). Mean and bootstrap standard error
    over trials (``n_boot`` resamples).

    Example
    -------
    >>> from cabra_models.experiments.rollout import record_demonstrations
    >>> from cabra_models.persistence.zoo import load_student, load_teacher
    >>> student = load_student()
    >>> heldout = record_demonstrations(load_teacher(), tasks=["FullReach"], delays=[50], directions=[0.0, 2.0])
    >>> ev = evaluate_student(student, heldout, record=True)
    >>> ranks = adapter_ranks(student, ev["rollouts"], n_boot=2)
    >>> sorted(ranks)
    ['adapter_mean', 'adapter_se', 'core_mean', 'core_se', 'union_mean', 'union_se']
    """
    from cabra_analysis.rank import bootstrap_effective_rank_np

    H, K = student.config.n_hidden, student.config.n_codes
    n_t = min(r["core"].shape[1] for r in rollouts)
    h = torch.cat([r["core"][:, :n_t:time_stride] for r in rollouts], 0)  # (N, T', H)
    if h.shape[0] > max_trials:
        h = h[torch.linspace(0, h.shape[0] - 1, max_trials).round().long()]
    N, T, _ = h.shape
    deltas = student.adapter_perturbation(h)  # (K, N, T, H)

    def stats(x: np.ndarray) -> tuple[float, float]:
        boots = bootstrap_effective_rank_np(x, n_boot=n_boot, seed=seed, threshold=threshold).astype(float)
        return float(boots.mean(-1).mean()), float(boots.std(-1, ddof=1).mean() if n_boot > 1 else 0.0)

    out = {}
    out["core_mean"], out["core_se"] = stats(h.numpy())
    out["adapter_mean"], out["adapter_se"] = stats(deltas.numpy())  # (K, ...) -> averaged over adapters
    union = deltas.permute(1, 0, 2, 3).reshape(N, K * T, H)  # samples of every adapter, per trial
    out["union_mean"], out["union_se"] = stats(union.numpy())
    return out


@torch.no_grad()
def forced_codes(student: Student, demos: Mapping):
    """Hand L1 under every forced (extension, retraction) code pair: a task x ext x ret DataArray.

    The boundary is the encoder's natural (argmax) one; the codes are overridden by one-hot codes,
    the decoder runs in closed loop and its hand is compared with the teacher's (mean over steps
    and trials, metres).

    Parameters
    ----------
    demos : dict (task, delay) -> Demonstrations
        A few directions and one delay are enough (the work is 25 rollouts per trial).

    Example
    -------
    >>> from cabra_models.experiments.rollout import record_demonstrations
    >>> from cabra_models.persistence.zoo import load_student, load_teacher
    >>> heldout = record_demonstrations(load_teacher(), tasks=["FullReach"], delays=[50], directions=[0.0])
    >>> table = forced_codes(load_student(), heldout)
    >>> table.dims, table.shape
    (('task', 'ext', 'ret'), (1, 5, 5))
    >>> int(np.argmin(table.sel(task="FullReach").values)) == 2 * 5 + (6 - 5)  # the natural pair (2, 6) is best
    True
    """
    import xarray as xr

    from cabra_analysis import dims

    cfg = student.config
    if not cfg.phase_split:
        raise ValueError("forced (extension, retraction) code pairs need the phase split (phase_split=True)")
    P = cfg.codes_per_segment
    ext_codes, ret_codes = list(range(P)), list(range(P, 2 * P))
    was = student.training
    student.eval()
    sums = np.zeros((cfg.n_tasks, P, P))
    counts = np.zeros(cfg.n_tasks)
    tasks_seen = set()
    for D, group in group_by_delay(demos).items():
        batch = batch_from_demonstrations(group)
        B = batch.obs.shape[0]
        enc = student.encode(batch.obs, batch.excitation, hard=True)
        rep = lambda x: x[None].expand(P, *x.shape).reshape(P * B, *x.shape[1:])  # noqa: E731
        err = torch.empty(P, P, B)  # (ext, ret, B)
        for i, e in enumerate(ext_codes):  # one extension code at a time: P * B rollouts in memory
            z = torch.zeros(P, B, 2, cfg.n_codes)
            z[:, :, 0, e] = 1.0
            for j, r in enumerate(ret_codes):
                z[j, :, 1, r] = 1.0
            dec = student.decode(rep(batch.cues), z.reshape(P * B, 2, cfg.n_codes), rep(enc.sigma))
            err[i] = (dec.hand - rep(batch.hand)).abs().sum(-1).mean(-1).reshape(P, B)
        for k in batch.task_index.unique().tolist():
            rows = batch.task_index == k
            sums[k] += err[:, :, rows].sum(-1).numpy()
            counts[k] += int(rows.sum())
            tasks_seen.add(k)
    student.train(was)
    ks = sorted(tasks_seen)
    table = sums[ks] / counts[ks, None, None]
    return xr.DataArray(table, dims=(dims.TASK, EXT, RET),
                        coords={dims.TASK: [FULL_TASKS[k] for k in ks], EXT: ext_codes, RET: ret_codes},
                        name="hand_l1",
                        attrs={"units": "m", "method": "forced one-hot codes, natural boundary, closed loop",
                               "residual_form": cfg.residual_form,
                               "checkpoint_hash": weights_hash(student)})


def _bootstrap_rank_ragged(trials: list[np.ndarray], n_boot: int, seed: int, threshold: float,
                           center: bool) -> tuple[float, float, int]:
    """Effective rank of trials of different lengths (each (T_i, H)): the rank of all of them pooled,
    and the mean and standard deviation (ddof 1: the bootstrap standard error) over ``n_boot``
    resamples of trials with replacement (their samples pooled)."""
    from cabra_analysis.rank import effective_rank_np

    trials = [t for t in trials if len(t)]
    if not trials:
        raise ValueError("no samples to take an effective rank of")
    grams = np.stack([t.T.astype(np.float64) @ t.astype(np.float64) for t in trials])  # (n, H, H)
    sums = np.stack([t.sum(0, dtype=np.float64) for t in trials])  # (n, H)
    counts = np.array([len(t) for t in trials], dtype=float)
    full = int(effective_rank_np(np.concatenate(trials), threshold, center))
    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(n_boot):
        w = np.bincount(rng.integers(0, len(trials), len(trials)), minlength=len(trials)).astype(float)
        gram = np.tensordot(w, grams, 1)
        if center:
            n = w @ counts
            mean = (w @ sums) / n
            gram = gram - n * np.outer(mean, mean)
        s2 = np.clip(np.linalg.eigvalsh(0.5 * (gram + gram.T))[::-1], 0, None)
        frac = np.cumsum(s2) / s2.sum()
        boots.append(int(np.sum(frac < threshold - 1e-12) + 1))
    boots = np.asarray(boots, dtype=float)
    return float(boots.mean()), float(boots.std(ddof=1)) if n_boot > 1 else 0.0, full


@torch.no_grad()
def rollout_ranks(student: Student, ds, *, state: str = "core", epoch: str | None = "movement",
                  time_stride: int = 1, center: bool = True, active_only: bool = True, adapters: str = "used",
                  n_boot: int = 10, seed: int = 0, threshold: float = 0.95) -> dict:
    """Effective ranks of Figure 4B from :func:`~cabra_models.experiments.rollout.student_rollouts`, with every
    choice the paper leaves open made explicit.

    Parameters
    ----------
    ds : xarray.Dataset
        Student rollouts (``core``, ``hidden``, ``delta``, ``segment_codes``, ``sigma``, ``epoch``).
    state : {"core", "hidden"}
        The manifold: the core state h_t, or the perturbed state h~_t the readout reads.
    epoch : str or None
        Only the samples of this epoch (``"movement"``); ``None``: every step (sample 0, the reset
        state, is always left out).
    time_stride : int
        Every ``time_stride``-th of those samples.
    center : bool
        Centre each unit over the samples (PCA variance) or not (second moment).
    active_only : bool
        Adapter k's perturbation Delta_k(h_t) only on the steps where k is the active code (the
        perturbation the network felt, ``delta``); ``False``: Delta_k(h_t) of every adapter on every
        sample (what training recorded, :func:`adapter_ranks`).
    adapters : {"used", "all"}
        The per-adapter rank averaged over the adapters some trial uses, or over all K.
    n_boot, seed, threshold
        Bootstrap over trials (resampled with replacement), its seed, and the variance fraction.

    Returns
    -------
    dict with ``core_mean``/``core_se``/``core_full`` (the manifold, ``state``), ``adapter_mean``/
    ``adapter_se`` (averaged over the adapters), ``union_mean``/``union_se``/``union_full`` (every
    adapter's samples together), ``per_adapter`` (code -> rank of all trials pooled), ``adapters``
    (the codes averaged over) and the settings.

    Example
    -------
    >>> from cabra_models.experiments.rollout import student_rollouts
    >>> from cabra_models.persistence.zoo import load_student, load_teacher
    >>> student = load_student()
    >>> ds = student_rollouts(student, load_teacher(), ["FullReach", "Figure8"], directions=[0.0, 1.0, 2.0])
    >>> r = rollout_ranks(student, ds, n_boot=3)
    >>> r["adapters"], r["core_mean"] > r["adapter_mean"]
    ([2, 3, 6, 9], True)
    """
    from cabra_analysis import dims

    if state not in ("core", "hidden"):
        raise ValueError(f'state: expected "core" or "hidden", got {state!r}')
    if adapters not in ("used", "all"):
        raise ValueError(f'adapters: expected "used" or "all", got {adapters!r}')
    missing = [v for v in (state, "delta", "segment_codes", "sigma") if v not in ds]
    if missing:
        raise ValueError(f"ds: student rollouts need the variable(s) {missing} (from student_rollouts)")
    keep = np.arange(ds.sizes[dims.TIME]) > 0
    if epoch is not None:
        labels = ds["epoch"].values
        if epoch not in set(labels):
            raise ValueError(f"epoch: {epoch!r} is not one of {sorted(set(labels))}")
        keep &= labels == epoch
    idx = np.flatnonzero(keep)[::time_stride]
    lead = (dims.TASK, dims.CONDITION, dims.REPEAT)

    def trials(name: str) -> np.ndarray:  # (N, T', H)
        x = ds[name].transpose(*lead, dims.TIME, ...).values[:, :, :, idx]
        return x.reshape(-1, len(idx), x.shape[-1])

    cfg = student.config
    H, K = cfg.n_hidden, cfg.n_codes
    man = trials(state)
    codes = ds["segment_codes"].transpose(*lead, "segment").values.reshape(-1, 2)  # (N, M)
    seg = (ds["sigma"].transpose(*lead, dims.TIME).values.reshape(len(codes), -1)[:, idx] > 0.5).astype(int)
    active = np.take_along_axis(codes, seg, 1)  # (N, T') the active code at each kept sample
    out: dict = {"state": state, "epoch": "all" if epoch is None else epoch, "time_stride": int(time_stride),
                 "center": bool(center), "active_only": bool(active_only), "adapter_set": adapters,
                 "n_trials": int(len(man)), "n_samples_per_trial": int(len(idx))}
    out["core_mean"], out["core_se"], out["core_full"] = _bootstrap_rank_ragged(list(man), n_boot, seed,
                                                                                threshold, center)
    used = sorted({int(c) for c in np.unique(active)})
    ks = used if adapters == "used" else list(range(K))
    per_k: dict[int, list[np.ndarray]] = {}
    if active_only:
        delta = trials("delta")
        for k in ks:
            per_k[k] = [d[a == k] for d, a in zip(delta, active)]
    else:
        h = torch.as_tensor(trials("core")).reshape(-1, H)
        for k in ks:
            dk = student.adapter_perturbation(h, k).reshape(man.shape)
            per_k[k] = list(dk.numpy())
    stats = {k: _bootstrap_rank_ragged(v, n_boot, seed, threshold, center) for k, v in per_k.items()
             if any(len(x) for x in v)}
    out["adapters"] = sorted(stats)
    out["per_adapter"] = {k: s[2] for k, s in stats.items()}
    out["adapter_mean"] = float(np.mean([s[0] for s in stats.values()]))
    out["adapter_se"] = float(np.mean([s[1] for s in stats.values()]))
    union = [np.concatenate([per_k[k][i] for k in stats]) for i in range(len(man))]
    out["union_mean"], out["union_se"], out["union_full"] = _bootstrap_rank_ragged(union, n_boot, seed,
                                                                                   threshold, center)
    return out
