"""``eval-teacher`` and ``eval-student``: held-out tables, against the shipped evaluations on request."""
from __future__ import annotations

import argparse
import dataclasses
import logging
from pathlib import Path

import numpy as np

from cabra_models.cli.models import student_from, teacher_from
from cabra_models.experiments.evaluate import (
    evaluate_student,
    evaluate_teacher,
    forced_codes,
)
from cabra_models.experiments.rollout import record_demonstrations
from cabra_models.persistence.demonstrations import load_demonstrations
from cabra_models.persistence.zoo import STUDENT_DIR, TEACHER_DIR, shipped_info
from cabra_models.plant.tasks import DELAYS, direction_grid

__all__ = ["add_parsers", "COMMANDS"]

log = logging.getLogger(__name__)


def add_parsers(sub, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("eval-teacher", help="held-out hand L1 per task of a teacher", parents=[common])
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="a training checkpoint or a shipped teacher's folder (default: the shipped teacher)")
    p.add_argument("--compare-shipped", action="store_true",
                   help="also print each task's difference from the evaluation shipped in data/teacher")
    p = sub.add_parser("eval-student", help="held-out hand L1 per task and natural code pairs of a student",
                       parents=[common])
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="a training checkpoint or a shipped student's folder (default: the shipped student)")
    p.add_argument("--teacher", type=Path, default=None,
                   help="record held-out demonstrations from this teacher checkpoint (default: the run's stored "
                        "demonstrations beside --checkpoint, else the shipped teacher)")
    p.add_argument("--forced", action="store_true", help="also print the forced-code table (8 directions, delay 50)")
    p.add_argument("--compare-shipped", action="store_true",
                   help="also print each task's difference from the evaluation shipped in data/student")


def eval_teacher(parser, args, argv) -> int:
    log.info("evaluating the teacher on the held-out conditions (10 speeds x 32 directions x 10 tasks) ...")
    ev = evaluate_teacher(teacher_from(args.checkpoint), progress=not args.quiet)
    _print_teacher(ev)
    if args.compare_shipped:
        shipped = shipped_info(TEACHER_DIR)["evaluation"]
        _print_differences({t: v["whole"] for t, v in ev.items()}, {t: v["whole"] for t, v in shipped.items()})
    return 0


def eval_student(parser, args, argv) -> int:
    log.info("evaluating the student on the held-out demonstrations (32 directions x 3 delays x 5 tasks) ...")
    student = student_from(args.checkpoint)
    stored = Path(args.checkpoint).parent / "demonstrations.pt" if args.checkpoint and not Path(args.checkpoint).is_dir() else None
    if args.teacher is None and stored is not None and stored.exists():
        heldout = load_demonstrations(stored)["heldout"]
    else:
        heldout = record_demonstrations(teacher_from(args.teacher), delays=DELAYS,
                                        directions=direction_grid("test"), seed=1)
    ev = evaluate_student(student, heldout, progress=not args.quiet)
    _print_student(ev)
    if args.compare_shipped:
        shipped = shipped_info(STUDENT_DIR)["evaluation"]["tasks"]
        _print_differences({t: v["hand_l1"] for t, v in ev["tasks"].items()},
                           {t: v["hand_l1"] for t, v in shipped.items()})
    if args.forced:
        few = {k: dataclasses.replace(v, **{f: getattr(v, f)[::4] for f in
                                            ("obs", "cues", "excitation", "hand", "direction")})
               for k, v in heldout.items() if k[1] == 50}
        table = forced_codes(student, few)
        for task in table.coords["task"].values:
            print(f"\nforced codes, {task}: hand L1 (m), rows extension code, columns retraction code")
            print(table.sel(task=task).to_pandas().round(4).to_string())
    return 0


def _print_teacher(ev: dict[str, dict[str, float]]) -> None:
    print(f"{'task':<16} {'whole trial (m)':>16} {'movement+hold (m)':>18}")
    for task, v in ev.items():
        print(f"{task:<16} {v['whole']:>16.4f} {v['movement_hold']:>18.4f}")
    whole = [v["whole"] for v in ev.values()]
    mov = [v["movement_hold"] for v in ev.values()]
    print(f"{'mean':<16} {np.mean(whole):>16.4f} {np.mean(mov):>18.4f}")
    print(f"{'worst':<16} {np.max(whole):>16.4f} {np.max(mov):>18.4f}")


def _print_student(ev: dict) -> None:
    print(f"{'task':<16} {'hand L1 (m)':>12} {'pair (ext, ret)':>16} {'pair agr.':>10} "
          f"{'ext code':>9} {'ext agr.':>9} {'ret code':>9} {'ret agr.':>9} {'boundary - mid':>15}")
    for task, v in ev["tasks"].items():
        pair = f"({v['code_pair'][0]}, {v['code_pair'][1]})"
        print(f"{task:<16} {v['hand_l1']:>12.4f} {pair:>16} {v['code_agreement']:>10.2f} "
              f"{v['ext_code']:>9} {v['ext_agreement']:>9.2f} {v['ret_code']:>9} {v['ret_agreement']:>9.2f} "
              f"{v['boundary_shift']:>15.1f}")
    print(f"{'mean':<16} {ev['mean']:>12.4f}")
    print(f"{'worst':<16} {ev['worst']:>12.4f}   distinct extension codes: {ev['distinct_ext_codes']}")


def _print_differences(ours: dict[str, float], shipped: dict[str, float]) -> None:
    print(f"\n{'task':<16} {'ours - shipped (m)':>20}")
    diffs = {t: ours[t] - shipped[t] for t in ours}
    for task, d in diffs.items():
        print(f"{task:<16} {d:>20.2e}")
    print(f"{'largest |diff|':<16} {max(abs(d) for d in diffs.values()):>20.2e}")


COMMANDS = {"eval-teacher": eval_teacher, "eval-student": eval_student}
