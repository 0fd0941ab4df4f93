"""Time one benchmark of two checkouts in alternation: the before/after comparison for a noisy machine.

    python tools/ab_bench.py OLD_TREE NEW_TREE {teacher,plant,student} [--rounds 6] [--repeats 3]

On a shared VM a core's speed can halve for minutes (``python -m cabra_models.bench`` prints the
matmul rate it found), so two timings taken a few minutes apart compare the machine, not the
code. Here each round runs the benchmark once per tree, each in a fresh process with that tree
first on ``sys.path``, in alternating order; the best round of each tree is the comparison
(noise only ever adds time), the median is shown beside it. Trees are checkouts of this
repository (``git worktree add /tmp/old <commit>``); both use the current environment's packages.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

#: per benchmark: the bench function's call and, from its result, the seconds being compared
MEASURES = {
    "teacher": ("bench_teacher(repeats={repeats})",
                "r['fused_fwd_bwd'][0] + r['optimizer'][0]"),
    "plant": ("bench_plant(repeats={repeats})", "r['ours_steps_fwd_bwd'][0]"),
    "student": ("bench_student(repeats={repeats}, threads={threads}, impls=('fused',))", "r['fused'][0]"),
}


def measure(tree: str, what: str, repeats: int, threads: int) -> float:
    """Seconds of one run of benchmark ``what`` with the cabra of ``tree`` (a fresh process)."""
    call, pick = MEASURES[what]
    code = (f"import sys; sys.path.insert(0, {tree!r}); import json; from cabra_models.bench import *; "
            f"r = {call.format(repeats=repeats, threads=threads)}; print('RESULT', json.dumps({pick}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return json.loads(next(line for line in out.splitlines() if line.startswith("RESULT")).split(" ", 1)[1])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("what", choices=sorted(MEASURES))
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--repeats", type=int, default=3, help="the benchmark's own repeats per run (it keeps the best)")
    p.add_argument("--threads", type=int, default=2, help="student only: torch threads")
    args = p.parse_args(argv)
    times: dict[str, list[float]] = {"old": [], "new": []}
    for r in range(args.rounds):
        order = ("old", "new") if r % 2 == 0 else ("new", "old")
        for which in order:
            times[which].append(measure(getattr(args, which), args.what, args.repeats, args.threads))
        print(f"round {r + 1}: old {times['old'][-1] * 1e3:8.1f} ms   new {times['new'][-1] * 1e3:8.1f} ms", flush=True)
    best = {k: min(v) for k, v in times.items()}
    for k, v in times.items():
        print(f"{k}: best {best[k] * 1e3:.1f} ms, median {statistics.median(v) * 1e3:.1f} ms  ({getattr(args, k)})")
    print(f"new / old, best of {args.rounds} rounds: {best['new'] / best['old']:.3f}")


if __name__ == "__main__":
    main()
