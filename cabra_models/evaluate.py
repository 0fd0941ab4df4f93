"""Held-out evaluation of trained networks: hand L1 per task, natural and forced codes, ranks.

* :func:`evaluate_teacher`: the teacher's held-out hand L1 per task (10 test speeds x 32
  directions, random delay, no noise), over the whole trial and over the movement and hold;
* :func:`evaluate_student`: the student's held-out hand L1 to the teacher per task under its
  encoder's natural (argmax) codes and boundary, and which codes each task takes;
* :func:`forced_codes`: hand L1 under every forced (extension, retraction) code pair (Figure 3);
* :func:`adapter_ranks`: effective ranks of the core, per adapter and of their union (Figure 4B).

Training calls the first two as its periodic evaluation; ``python -m cabra_models eval-teacher``
and ``eval-student`` print them for a checkpoint.
"""
from __future__ import annotations

from collections import Counter
from typing import Mapping

import numpy as np
import torch

from cabra_models.checkpoint import weights_hash
from cabra_models.rollout import batch_from_demonstrations, group_by_delay
from cabra_models.student import Student
from cabra_models.tasks import FULL_TASKS, TASK_NAMES, eval_batches
from cabra_models.teacher import Teacher

__all__ = ["EXT", "RET", "adapter_ranks", "evaluate_student", "evaluate_teacher", "forced_codes",
           "summarise_teacher"]

EXT, RET = "ext", "ret"  # dimension names of the forced-code table


@torch.no_grad()
def evaluate_teacher(teacher: Teacher, tasks=TASK_NAMES, seed: int = 1234) -> dict[str, dict[str, float]]:
    """Hand L1 (m) per task on the held-out conditions (10 test speeds x 32 directions, random
    delay per batch, no noise): over the whole trial, and over the movement + hold epochs.

    Example
    -------
    >>> from cabra_models.teacher import TeacherConfig
    >>> ev = evaluate_teacher(Teacher(TeacherConfig(n_hidden=8)), tasks=["HalfReach"])
    >>> sorted(ev["HalfReach"])
    ['movement_hold', 'whole']
    """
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


def summarise_teacher(ev: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Mean and worst whole-trial hand L1 over the tasks of an :func:`evaluate_teacher` result."""
    vals = [v["whole"] for v in ev.values()]
    return {"mean": float(np.mean(vals)), "worst": float(np.max(vals))}


@torch.no_grad()
def evaluate_student(student: Student, demos: Mapping, *, record: bool = False) -> dict:
    """Held-out hand L1 to the teacher per task, with the encoder's natural (argmax) codes and boundary.

    Parameters
    ----------
    demos : dict (task, delay) -> Demonstrations
        Held-out demonstrations (e.g. the 32 test directions at every delay).
    record : bool
        Also return the decoder's core states and codes (``"rollouts"``), for :func:`adapter_ranks`.

    Returns
    -------
    dict with ``tasks`` (per task: ``hand_l1`` in m, the majority ``code_pair`` (ext, ret) and the
    fraction of trials that chose it, ``code_agreement``; the majority extension and retraction codes
    on their own, ``ext_code``/``ret_code``, with ``ext_agreement``/``ret_agreement``; the mean
    boundary step minus the midpoint), ``mean`` and ``worst`` hand L1, and ``distinct_ext_codes``
    (how many different majority extension codes the tasks use).

    Example
    -------
    >>> from cabra_models.rollout import record_demonstrations
    >>> from cabra_models.shipped import load_student, load_teacher
    >>> heldout = record_demonstrations(load_teacher(), tasks=["FullReach"], delays=[50], directions=[0.0, 2.0])
    >>> ev = evaluate_student(load_student(), heldout)
    >>> ev["tasks"]["FullReach"]["hand_l1"] < 0.01, ev["tasks"]["FullReach"]["code_pair"]
    (True, (3, 7))
    """
    was = student.training
    student.eval()
    err: dict[int, list] = {}
    pairs: dict[int, list] = {}
    shift: dict[int, list] = {}
    rollouts = []
    for D, group in group_by_delay(demos).items():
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
    >>> from cabra_models.rollout import record_demonstrations
    >>> from cabra_models.shipped import load_student, load_teacher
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
    flat = h.reshape(N * T, H)
    deltas = torch.stack([torch.tanh(flat @ student.adapter_in[k].T) @ student.adapter_out[k].T
                          for k in range(K)], 0).reshape(K, N, T, H)  # (K, N, T, H)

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
    >>> from cabra_models.rollout import record_demonstrations
    >>> from cabra_models.shipped import load_student, load_teacher
    >>> heldout = record_demonstrations(load_teacher(), tasks=["FullReach"], delays=[50], directions=[0.0])
    >>> table = forced_codes(load_student(), heldout)
    >>> table.dims, table.shape
    (('task', 'ext', 'ret'), (1, 5, 5))
    >>> int(np.argmin(table.sel(task="FullReach").values)) == 3 * 5 + (7 - 5)  # the natural pair (3, 7) is best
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
        z = torch.zeros(P, P, B, 2, cfg.n_codes)
        for i, e in enumerate(ext_codes):
            for j, r in enumerate(ret_codes):
                z[i, j, :, 0, e] = 1.0
                z[i, j, :, 1, r] = 1.0
        rep = lambda x: x[None].expand(P * P, *x.shape).reshape(P * P * B, *x.shape[1:])  # noqa: E731
        dec = student.decode(rep(batch.cues), z.reshape(P * P * B, 2, cfg.n_codes), rep(enc.sigma))
        err = (dec.hand - rep(batch.hand)).abs().sum(-1).mean(-1).reshape(P, P, B)  # (ext, ret, B)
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
