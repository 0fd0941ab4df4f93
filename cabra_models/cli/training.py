"""``train-teacher`` and ``train-student``: resumable trainings that never replace a run unasked."""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from cabra_models.cli.flags import add_config_flags, build_config, config_values
from cabra_models.cli.models import teacher_from
from cabra_models.networks.student import StudentConfig
from cabra_models.persistence.checkpoint import load_checkpoint
from cabra_models.training.loop import NonFiniteLoss
from cabra_models.training.student import StudentTrainConfig, train_student
from cabra_models.training.teacher import TeacherTrainConfig, train_teacher

__all__ = ["add_parsers", "COMMANDS"]


def add_parsers(sub, common: argparse.ArgumentParser) -> None:
    def training(name: str, help: str, train_cls, model_cls=None):
        p = sub.add_parser(name, help=help, parents=[common])
        p.add_argument("--out", type=Path, required=True, help="run folder (config.json, checkpoint.pt, best.pt)")
        p.add_argument("--resume", action="store_true",
                       help="continue the run in --out; schedule flags given with it replace the stored ones")
        p.add_argument("--overwrite", action="store_true",
                       help="start a new run in --out even though one is there (it is replaced)")
        p.add_argument("--stop-after", type=int, default=None, help="stop after this many iterations")
        add_config_flags(p, train_cls)
        if model_cls is not None:
            add_config_flags(p, model_cls, prefix="model-")
        return p

    training("train-teacher", "train the rule-conditioned teacher", TeacherTrainConfig)
    p = training("train-student", "train the CABRA student on the teacher's compound demonstrations",
                 StudentTrainConfig, StudentConfig)
    p.add_argument("--teacher", type=Path, default=None,
                   help="teacher training checkpoint to record demonstrations from (default: the shipped teacher)")


def check_run_folder(parser: argparse.ArgumentParser, out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse to start over an existing run without ``--overwrite``, and to resume where there is none."""
    ckpt = out / "checkpoint.pt"
    if resume and overwrite:
        parser.error("--resume continues the run in --out and --overwrite replaces it: give one")
    if resume and not ckpt.exists():
        parser.error(f"--resume: there is no run to resume in {out} (no checkpoint.pt); check --out, or drop "
                     f"--resume to start one")
    if not resume and not overwrite and ckpt.exists():
        parser.error(f"{out} holds a run (checkpoint.pt): add --resume to continue it, or --overwrite to "
                     f"replace it with a new one")


def _schedule(parser, args, train_cls, kind: str):
    """The training config from the flags; with ``--resume``, the stored one updated by them
    (None when nothing changes it)."""
    given = config_values(train_cls, args)
    if args.resume:
        if not given:
            return None
        stored = load_checkpoint(args.out / "checkpoint.pt", kind=kind)["train_config"]
        base = dataclasses.asdict(train_cls.from_stored(stored))
        return build_config(parser, train_cls, {**base, **given})
    return build_config(parser, train_cls, given)


def run(parser, args, argv) -> int:
    check_run_folder(parser, args.out, args.resume, args.overwrite)
    try:
        if args.command == "train-teacher":
            train_teacher(args.out, train_config=_schedule(parser, args, TeacherTrainConfig, "teacher"),
                          resume=args.resume, progress=not args.quiet, stop_after=args.stop_after)
        else:
            model_flags = config_values(StudentConfig, args, "model-")
            if args.resume and model_flags:
                parser.error(f"a resumed run keeps its model: drop "
                             f"{sorted('--model-' + k.replace('_', '-') for k in model_flags)}")
            train_config = _schedule(parser, args, StudentTrainConfig, "student")
            model_config = None if args.resume else build_config(parser, StudentConfig, model_flags)
            if not args.resume and train_config is None:
                train_config = StudentTrainConfig()
            train_student(args.out, None if args.resume else teacher_from(args.teacher), model_config=model_config,
                          train_config=train_config, resume=args.resume, progress=not args.quiet,
                          stop_after=args.stop_after)
    except NonFiniteLoss as err:
        print(f"stopped: {err}", file=sys.stderr)
        return 3
    return 0


COMMANDS = {"train-teacher": run, "train-student": run}
