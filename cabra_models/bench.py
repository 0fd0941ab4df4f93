"""Benchmarks, run as commands (never as timed tests).

``python -m cabra_models.bench plant``
    motornet 0.3.0 against our arm on the same work in one run: batch 32, 200 steps of random
    excitations, forward + backward of a hand loss, 2 threads; prints both times and the ratio,
    for our fused rollout and our per-step closed-loop path, and the forward-only rollout time.
    motornet comes with the ``test`` extra (``pip install -e .[test]``).

The cores must be idle: a benchmark timed beside a training run is meaningless.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from cabra_models.arm import STATE_LAYOUT, START_POSTURE, Arm


def _best_of(fn, repeats: int) -> float:
    fn()  # warm-up (compilation, allocator)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def bench_plant(batch: int = 32, steps: int = 200, threads: int = 2, repeats: int = 5) -> dict[str, float]:
    """Time motornet and our arm on identical work; returns the timings in seconds."""
    torch.set_num_threads(threads)
    gen = torch.Generator().manual_seed(0)
    U = torch.rand(batch, steps, 6, generator=gen)
    weights = torch.randn(batch, steps, 2, generator=gen)
    arm = Arm()
    s0 = arm.reset(batch_size=batch)
    results: dict[str, float] = {}

    def ours_rollout():
        u = U.clone().requires_grad_(True)
        hand = arm.rollout(s0, u)[..., STATE_LAYOUT["hand"]]
        (hand * weights).sum().backward()

    def ours_steps():
        u = U.clone().requires_grad_(True)
        state, hands = s0, []
        for t, u_t in enumerate(u.unbind(1)):
            state = arm.step(state, u_t)
            hands.append(arm.hand(state))
        (torch.stack(hands, 1) * weights).sum().backward()

    def ours_forward():
        with torch.no_grad():
            arm.rollout(s0, U)

    results["ours_rollout_fwd_bwd"] = _best_of(ours_rollout, repeats)
    results["ours_steps_fwd_bwd"] = _best_of(ours_steps, repeats)
    results["ours_rollout_fwd_nograd"] = _best_of(ours_forward, repeats)
    try:
        import motornet as mn
    except ImportError:  # pragma: no cover - depends on the environment
        mn = None
    if mn is not None:
        eff = mn.effector.RigidTendonArm26(muscle=mn.muscle.MujocoHillMuscle())
        q0 = torch.tensor([START_POSTURE] * batch, dtype=torch.float32)

        def motornet_fwd_bwd():
            u = U.clone().requires_grad_(True)
            eff.reset(options={"batch_size": batch, "joint_state": q0})
            hands = []
            for u_t in u.unbind(1):
                eff.step(u_t)
                hands.append(eff.states["fingertip"])
            (torch.stack(hands, 1) * weights).sum().backward()

        def motornet_fwd():
            with torch.no_grad():
                eff.reset(options={"batch_size": batch, "joint_state": q0})
                for u_t in U.unbind(1):
                    eff.step(u_t)

        results["motornet_fwd_bwd"] = _best_of(motornet_fwd_bwd, max(2, repeats // 2))
        results["motornet_fwd_nograd"] = _best_of(motornet_fwd, max(2, repeats // 2))
    return results


def _report_plant(res: dict[str, tuple[float, float]], batch: int, steps: int, threads: int) -> None:
    print(f"plant: batch {batch}, {steps} steps, {threads} threads, best (median) of repeats")
    ref = res.get("motornet_fwd_bwd")
    ref_fwd = res.get("motornet_fwd_nograd")
    rows = [
        ("motornet 0.3.0, fwd+bwd", "motornet_fwd_bwd", None),
        ("ours, fused rollout, fwd+bwd", "ours_rollout_fwd_bwd", ref),
        ("ours, per-step (closed loop), fwd+bwd", "ours_steps_fwd_bwd", ref),
        ("motornet 0.3.0, forward only", "motornet_fwd_nograd", None),
        ("ours, fused rollout, forward only", "ours_rollout_fwd_nograd", ref_fwd),
    ]
    for label, key, base in rows:
        if key not in res:
            print(f"  {label:<42} (motornet not installed)")
            continue
        best, median = res[key]
        ratio = f"   {base[0] / best:7.1f}x faster than motornet" if base else ""
        print(f"  {label:<42} {best * 1e3:9.2f} ms ({median * 1e3:.2f}){ratio}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m cabra_models.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("plant", help="our arm against motornet")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    if load > 0.5:
        print(f"warning: load average {load:.2f}: other processes share the cores, timings are unreliable")
    if args.what == "plant":
        res = bench_plant(args.batch, args.steps, args.threads, args.repeats)
        _report_plant(res, args.batch, args.steps, args.threads)


if __name__ == "__main__":
    main()
