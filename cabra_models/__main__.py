"""Command line: ``python -m cabra_models {train-teacher,eval-teacher,ship-teacher} ...``.

Examples
--------
Train (resumable; Ctrl-C or a lost session loses at most ``--checkpoint-every`` iterations)::

    python -m cabra_models train-teacher --out runs/teacher --iterations 60000
    python -m cabra_models train-teacher --out runs/teacher --resume

Evaluate the shipped teacher (prints the per-task held-out table)::

    python -m cabra_models eval-teacher
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

from cabra_models.train import TrainConfig

DATA_DIR = Path(__file__).resolve().parent.parent / "data"


def _add_dataclass_flags(parser: argparse.ArgumentParser, cls) -> None:
    for f in dataclasses.fields(cls):
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=None,
                            help=f"default {f.default}")


def _print_table(ev: dict[str, dict[str, float]]) -> None:
    import numpy as np

    print(f"{'task':<16} {'whole trial (m)':>16} {'movement+hold (m)':>18}")
    for task, v in ev.items():
        print(f"{task:<16} {v['whole']:>16.4f} {v['movement_hold']:>18.4f}")
    whole = [v["whole"] for v in ev.values()]
    mov = [v["movement_hold"] for v in ev.values()]
    print(f"{'mean':<16} {np.mean(whole):>16.4f} {np.mean(mov):>18.4f}")
    print(f"{'worst':<16} {np.max(whole):>16.4f} {np.max(mov):>18.4f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cabra_models", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar or log lines")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("train-teacher", help="train the rule-conditioned teacher")
    p.add_argument("--out", type=Path, required=True, help="run folder (checkpoint.pt, best.pt)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--stop-after", type=int, default=None, help="stop after this many iterations")
    _add_dataclass_flags(p, TrainConfig)

    p = sub.add_parser("eval-teacher", help="held-out hand L1 per task of a teacher")
    p.add_argument("--checkpoint", type=Path, default=None, help="a training checkpoint (default: shipped)")

    p = sub.add_parser("ship-teacher", help="export a training checkpoint to data/teacher")
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--dest", type=Path, default=DATA_DIR / "teacher")

    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")

    if args.command == "train-teacher":
        from cabra_models.train import NonFiniteLoss, train_teacher

        try:
            overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
                         if getattr(args, f.name) is not None}
            config = None
            if args.resume and overrides:  # change the stored schedule of the run being resumed
                from cabra_models.checkpoint import load_checkpoint

                stored = load_checkpoint(args.out / "checkpoint.pt", kind="teacher")["train_config"]
                config = TrainConfig(**{**stored, **overrides})
            elif not args.resume:
                config = TrainConfig(**overrides)
            train_teacher(args.out, train_config=config, resume=args.resume,
                          progress=not args.quiet, stop_after=args.stop_after)
        except NonFiniteLoss as err:
            print(f"stopped: {err}", file=sys.stderr)
            return 3
        return 0
    if args.command == "eval-teacher":
        from cabra_models.train import evaluate_teacher, load_teacher_checkpoint
        from cabra_models.shipped import load_teacher

        teacher = load_teacher_checkpoint(args.checkpoint) if args.checkpoint else load_teacher()
        _print_table(evaluate_teacher(teacher))
        return 0
    if args.command == "ship-teacher":
        from cabra_models.shipped import ship_teacher

        print(ship_teacher(args.checkpoint, args.dest))
        return 0
    return 2


if __name__ == "__main__":
    sys.exit(main())
