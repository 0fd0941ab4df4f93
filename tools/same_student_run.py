"""A short student training at the paper's size with any checkout, and the comparison of two such runs.

    python tools/same_student_run.py run TREE OUT [--iterations 200]
    python tools/same_student_run.py compare OUT_A OUT_B

``run`` trains the No-DIAYN recipe (``cabra_models.training.recipes``, "no-diayn") from seed 0 on the shipped
teacher's demonstrations, with the cabra of the checkout at ``TREE`` first on ``sys.path``, one
thread, logging every iteration's losses. ``compare`` prints, for each logged loss part, the
largest relative difference between the two runs and the iteration where it occurred: the check
that a change to the training's kernels leaves the losses at float32 rounding. Run the two trees
side by side (one core each); at about 2-3 s an iteration here, 200 iterations take 8-10 minutes.
"""
from __future__ import annotations

import argparse
import sys

RECIPE = ["--lr", "1e-3", "--lr-final", "1e-4", "--model-kl-z-over", "batch", "--model-entropy-z", "0.1",
          "--model-tau-z-grad", "1.0", "--model-diayn", "0", "--seed", "0",
          "--log-every", "1", "--snapshot-every", "0", "--checkpoint-every", "50"]


def run(tree: str, out: str, iterations: int, threads: int = 1) -> None:
    sys.path.insert(0, tree)
    import cabra_models
    from cabra_models.cli import main

    print("cabra from", cabra_models.__file__, flush=True)
    main(["train-student", "--out", out, "--iterations", str(iterations), "--warm-iterations",
          str(iterations // 2), "--eval-every", str(iterations), "--threads", str(threads), *RECIPE])


def train_rows(out: str) -> list[dict]:
    import torch

    return torch.load(f"{out}/checkpoint.pt", map_location="cpu", weights_only=False)["history"]["train"]


def compare(a: str, b: str) -> None:
    rows_a, rows_b = train_rows(a), train_rows(b)
    if len(rows_a) != len(rows_b):
        raise SystemExit(f"the runs logged {len(rows_a)} and {len(rows_b)} rows: not the same schedule")
    keys = [k for k, v in rows_a[0].items() if isinstance(v, float) and k in rows_b[0] and k != "seconds"]
    print(f"{len(rows_a)} logged iterations; largest relative difference of each logged value:")
    for key in keys:
        rel = [abs(x[key] - y[key]) / max(abs(x[key]), abs(y[key]), 1e-30) for x, y in zip(rows_a, rows_b)]
        worst = max(range(len(rel)), key=rel.__getitem__)
        first = rel[0]
        above = [next((rows_a[i].get("iteration", i) for i, r in enumerate(rel) if r > bound), None)
                 for bound in (1e-6, 1e-3)]
        print(f"  {key:14s} {rel[worst]:9.2e} at iteration {rows_a[worst].get('iteration', worst)}; "
              f"first row {first:9.2e}; first above 1e-6 / 1e-3 at iteration {above[0]} / {above[1]}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run")
    r.add_argument("tree")
    r.add_argument("out")
    r.add_argument("--iterations", type=int, default=200)
    r.add_argument("--threads", type=int, default=1,
                   help="torch threads; 2 against 1 is a control: the same code, other float32 rounding")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    args = p.parse_args(argv)
    if args.what == "run":
        run(args.tree, args.out, args.iterations, args.threads)
    else:
        compare(args.a, args.b)


if __name__ == "__main__":
    main()
