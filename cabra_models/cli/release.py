"""``ship-teacher`` and ``ship-student``: a training checkpoint exported to a model folder."""
from __future__ import annotations

import argparse
from pathlib import Path

from cabra_models.persistence.zoo import STUDENT_DIR, TEACHER_DIR
from cabra_models.release.ship import FLOAT16_TOLERANCE, ship_student, ship_teacher
from cabra_models.runtime import torch_settings

__all__ = ["add_parsers", "COMMANDS"]


def add_parsers(sub, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("ship-teacher", help="export a training checkpoint to a model folder", parents=[common])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--dest", type=Path, required=True,
                   help=f"model folder to write, named every time (the shipped teacher is {_shown(TEACHER_DIR)})")
    p = sub.add_parser("ship-student", help="export a student training checkpoint to a model folder",
                       parents=[common])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--dest", type=Path, required=True,
                   help=f"model folder to write, named every time (the shipped student is {_shown(STUDENT_DIR)})")
    p.add_argument("--half", action="store_true",
                   help=f"float16 weights, unless that moves a task's held-out hand L1 by more than "
                        f"{FLOAT16_TOLERANCE:g} m")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads for the evaluations (default 1, so that two ship commands side by side "
                        "do not oversubscribe the cores)")
    p.add_argument("--no-snapshots", action="store_true",
                   help="leave the run's weight snapshots out (extra seeds and ablations: their Figure 4 "
                        "quantities are in the history)")


def _shown(path: Path) -> str:
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def run_ship_teacher(parser, args, argv) -> int:
    print(ship_teacher(args.checkpoint, args.dest))
    return 0


def run_ship_student(parser, args, argv) -> int:
    with torch_settings(threads=args.threads):
        print(ship_student(args.checkpoint, args.dest, half=args.half, snapshots=not args.no_snapshots))
    return 0


COMMANDS = {"ship-teacher": run_ship_teacher, "ship-student": run_ship_student}
