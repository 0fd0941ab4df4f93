"""Command line: ``python -m cabra_models {train-teacher,eval-teacher,ship-teacher,train-student,eval-student,ship-student} ...``.

Examples
--------
Train (resumable; Ctrl-C or a lost session loses at most ``--checkpoint-every`` iterations)::

    python -m cabra_models train-teacher --out runs/teacher --iterations 60000
    python -m cabra_models train-teacher --out runs/teacher --resume

Evaluate the shipped teacher (prints the per-task held-out table)::

    python -m cabra_models eval-teacher

Train and evaluate the student (demonstrations recorded once from the teacher, into the run)::

    python -m cabra_models train-student --out runs/student --teacher runs/teacher/best.pt
    python -m cabra_models eval-student --checkpoint runs/student/best.pt --forced
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

from cabra_models.train import TrainConfig

DATA_DIR = Path(__file__).resolve().parent.parent / "data"


def _argument_type(parse):
    """A field's ``metadata["parse"]`` as an argparse type that shows the parser's own error message."""
    def convert(text: str):
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from err
    return convert


def _add_dataclass_flags(parser: argparse.ArgumentParser, cls) -> None:
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kind = _argument_type(f.metadata["parse"]) if "parse" in f.metadata else type(default)
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=None, help=f"default {default}")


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

    _add_student_commands(sub)

    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")

    if args.command == "train-teacher":
        from cabra_models.train import NonFiniteLoss, train_teacher

        try:
            schedule = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
                         if getattr(args, f.name) is not None}
            if args.resume and schedule:  # change the stored schedule of the run being resumed
                from cabra_models.checkpoint import load_checkpoint

                stored = load_checkpoint(args.out / "checkpoint.pt", kind="teacher")["train_config"]
                schedule = {**stored, **schedule}
            try:
                config = TrainConfig(**schedule) if schedule or not args.resume else None
            except ValueError as err:  # an inconsistent schedule, e.g. task_weights with curriculum
                parser.error(str(err))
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
    if args.command in ("train-student", "eval-student", "ship-student"):
        return _run_student_command(args)
    return 2


# ---- the student (train-student, eval-student, ship-student) ------------------------------------
def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _add_flags(parser: argparse.ArgumentParser, cls, prefix: str = "") -> None:
    for f in dataclasses.fields(cls):
        kind = _bool if isinstance(f.default, bool) else float if f.default is None else type(f.default)
        parser.add_argument(f"--{prefix}{f.name.replace('_', '-')}", dest=f"{prefix.replace('-', '_')}{f.name}",
                            type=kind, default=None, help=f"default {f.default}")


def _values(cls, args, prefix: str = "") -> dict:
    return {f.name: getattr(args, f"{prefix}{f.name}") for f in dataclasses.fields(cls)
            if getattr(args, f"{prefix}{f.name}") is not None}


def _add_student_commands(sub) -> None:
    from cabra_models.student import StudentConfig
    from cabra_models.train_student import StudentTrainConfig

    p = sub.add_parser("train-student", help="train the CABRA student on the teacher's compound demonstrations",
                       description="Schedule flags as listed; model flags carry the prefix --model- "
                                   "(e.g. --model-residual-form accumulate --model-diayn 0).")
    p.add_argument("--out", type=Path, required=True, help="run folder (checkpoint.pt, best.pt, demonstrations.pt)")
    p.add_argument("--teacher", type=Path, default=None,
                   help="teacher training checkpoint to record demonstrations from (default: the shipped teacher)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--stop-after", type=int, default=None, help="stop after this many iterations")
    _add_flags(p, StudentTrainConfig)
    _add_flags(p, StudentConfig, prefix="model-")

    p = sub.add_parser("eval-student", help="held-out hand L1 per task and natural code pairs of a student")
    p.add_argument("--checkpoint", type=Path, default=None, help="a training checkpoint (default: shipped)")
    p.add_argument("--teacher", type=Path, default=None,
                   help="record held-out demonstrations from this teacher checkpoint (default: the run's stored "
                        "demonstrations beside --checkpoint, else the shipped teacher)")
    p.add_argument("--forced", action="store_true", help="also print the forced-code table (8 directions, delay 50)")

    p = sub.add_parser("ship-student", help="export a student training checkpoint to data/student")
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--dest", type=Path, default=DATA_DIR / "student")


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


def _teacher_from(path):
    from cabra_models.shipped import load_teacher
    from cabra_models.train import load_teacher_checkpoint

    return load_teacher_checkpoint(path) if path else load_teacher()


def _run_student_command(args) -> int:
    from cabra_models.student import StudentConfig, evaluate_student, forced_codes
    from cabra_models.train_student import StudentTrainConfig

    if args.command == "train-student":
        from cabra_models.train import NonFiniteLoss
        from cabra_models.train_student import train_student

        resuming = args.resume and (args.out / "checkpoint.pt").exists()
        teacher = None if resuming else _teacher_from(args.teacher)
        schedule = _values(StudentTrainConfig, args)
        if resuming:  # flags given with --resume change the stored schedule; the model stays as stored
            from cabra_models.checkpoint import load_checkpoint

            stored = load_checkpoint(args.out / "checkpoint.pt", kind="student")["train_config"]
            train_config = StudentTrainConfig(**{**stored, **schedule}) if schedule else None
        else:
            train_config = StudentTrainConfig(**schedule)
        try:
            train_student(args.out, teacher, model_config=StudentConfig(**_values(StudentConfig, args, "model_")),
                          train_config=train_config, resume=args.resume,
                          progress=not args.quiet, stop_after=args.stop_after)
        except NonFiniteLoss as err:
            print(f"stopped: {err}", file=sys.stderr)
            return 3
        return 0
    if args.command == "eval-student":
        from cabra_models.rollout import record_demonstrations
        from cabra_models.shipped import load_student
        from cabra_models.tasks import DELAYS, direction_grid
        from cabra_models.train_student import load_demonstrations, load_student_checkpoint

        student = load_student_checkpoint(args.checkpoint) if args.checkpoint else load_student()
        stored = args.checkpoint.parent / "demonstrations.pt" if args.checkpoint else None
        if args.teacher is None and stored is not None and stored.exists():
            heldout = load_demonstrations(stored)["heldout"]
        else:
            heldout = record_demonstrations(_teacher_from(args.teacher), delays=DELAYS,
                                            directions=direction_grid("test"), seed=1)
        _print_student(evaluate_student(student, heldout))
        if args.forced:
            few = {k: v for k, v in heldout.items() if k[1] == 50}
            few = {k: type(v)(**{**v.__dict__, **{f: getattr(v, f)[::4] for f in
                                                 ("obs", "task_inputs", "excitation", "hand", "direction")}})
                   for k, v in few.items()}
            table = forced_codes(student, few)
            for task in table.coords["task"].values:
                print(f"\nforced codes, {task}: hand L1 (m), rows extension code, columns retraction code")
                print(table.sel(task=task).to_pandas().round(4).to_string())
        return 0
    if args.command == "ship-student":
        from cabra_models.shipped import ship_student

        print(ship_student(args.checkpoint, args.dest))
        return 0
    return 2


if __name__ == "__main__":
    sys.exit(main())
