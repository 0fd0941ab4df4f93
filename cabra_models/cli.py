"""Command line: ``python -m cabra_models {train-teacher,eval-teacher,ship-teacher,train-student,eval-student,ship-student,transfer} ...``.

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

Compositional transfer of the shipped teacher and student (Figures 6, S1, S4; writes
``data/transfer/transfer.nc`` and prints teacher vs student)::

    python -m cabra_models transfer

Every field of a training config is a flag (``--lr``, ``--eval-every``); the student's model
config takes the prefix ``--model-`` (``--model-diayn 0``). A flag that a command does not have
is refused, and so is a model flag given with ``--resume`` (a resumed run keeps its model).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import types
import typing
from pathlib import Path

from cabra_models.shipped import DATA_DIR

__all__ = ["add_config_flags", "config_values", "main"]


# ---------------------------------------------------------------------- one flag builder
def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _parser_type(parse):
    """A field's ``metadata["parse"]`` as an argparse type that shows the parser's own message."""
    def convert(text: str):
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from err
    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


def _flag_type(cls, f: dataclasses.Field):
    if "parse" in f.metadata:
        return _parser_type(f.metadata["parse"])
    hint = typing.get_type_hints(cls)[f.name]
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:  # float | None
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    if hint is bool:
        return _bool
    if hint in (int, float, str):
        return hint
    raise TypeError(f"{cls.__name__}.{f.name}: no command-line form for {hint}; give the field a "
                    f'metadata={{"parse": ...}}')


def add_config_flags(parser: argparse.ArgumentParser, cls, prefix: str = "") -> None:
    """One ``--[prefix]field-name`` flag per field of dataclass ``cls``, typed from its annotation
    (booleans as true/false) or its ``metadata["parse"]``; unset flags stay ``None``."""
    group = parser.add_argument_group(f"{cls.__name__} ({'--' + prefix + '...' if prefix else 'flags'})")
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        group.add_argument(f"--{prefix}{f.name.replace('_', '-')}", dest=f"{prefix.replace('-', '_')}{f.name}",
                           type=_flag_type(cls, f), default=None, help=f"default {default}")


def config_values(cls, args: argparse.Namespace, prefix: str = "") -> dict:
    """The fields of ``cls`` whose flags were given, as {field: value}."""
    key = prefix.replace("-", "_")
    return {f.name: getattr(args, f"{key}{f.name}") for f in dataclasses.fields(cls)
            if getattr(args, f"{key}{f.name}") is not None}


def _build(parser: argparse.ArgumentParser, cls, values: dict):
    """``cls(**values)``, a config error reported as a usage error (exit 2) naming the flag."""
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        parser.error(str(err))


# ---------------------------------------------------------------------- parser
def _parser() -> argparse.ArgumentParser:
    from cabra_models.student import StudentConfig
    from cabra_models.training.student import StudentTrainConfig
    from cabra_models.training.teacher import TeacherTrainConfig
    from cabra_models.transfer import TransferConfig

    parser = argparse.ArgumentParser(prog="python -m cabra_models", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar or log lines")
    sub = parser.add_subparsers(dest="command", required=True)

    def training(name: str, help: str, train_cls, model_cls=None):
        p = sub.add_parser(name, help=help)
        p.add_argument("--out", type=Path, required=True, help="run folder (config.json, checkpoint.pt, best.pt)")
        p.add_argument("--resume", action="store_true",
                       help="continue the run in --out; schedule flags given with it replace the stored ones")
        p.add_argument("--stop-after", type=int, default=None, help="stop after this many iterations")
        add_config_flags(p, train_cls)
        if model_cls is not None:
            add_config_flags(p, model_cls, prefix="model-")
        return p

    training("train-teacher", "train the rule-conditioned teacher", TeacherTrainConfig)
    p = sub.add_parser("eval-teacher", help="held-out hand L1 per task of a teacher")
    p.add_argument("--checkpoint", type=Path, default=None, help="a training checkpoint (default: shipped)")
    p.add_argument("--compare-shipped", action="store_true",
                   help="also print each task's difference from the evaluation shipped in data/teacher")
    p = sub.add_parser("ship-teacher", help="export a training checkpoint to data/teacher")
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--dest", type=Path, default=DATA_DIR / "teacher")

    p = training("train-student", "train the CABRA student on the teacher's compound demonstrations",
                 StudentTrainConfig, StudentConfig)
    p.add_argument("--teacher", type=Path, default=None,
                   help="teacher training checkpoint to record demonstrations from (default: the shipped teacher)")
    p = sub.add_parser("eval-student", help="held-out hand L1 per task and natural code pairs of a student")
    p.add_argument("--checkpoint", type=Path, default=None, help="a training checkpoint (default: shipped)")
    p.add_argument("--teacher", type=Path, default=None,
                   help="record held-out demonstrations from this teacher checkpoint (default: the run's stored "
                        "demonstrations beside --checkpoint, else the shipped teacher)")
    p.add_argument("--forced", action="store_true", help="also print the forced-code table (8 directions, delay 50)")
    p.add_argument("--compare-shipped", action="store_true",
                   help="also print each task's difference from the evaluation shipped in data/student")
    p = sub.add_parser("ship-student", help="export a student training checkpoint to data/student")
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--dest", type=Path, default=DATA_DIR / "student")
    p.add_argument("--half", action="store_true",
                   help="float16 weights, unless that moves a task's held-out hand L1 by more than 1e-4 m")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads for the evaluations (default 1: torch's default of all cores made two "
                        "ship commands side by side oversubscribe the cores)")
    p.add_argument("--no-snapshots", action="store_true",
                   help="leave the run's weight snapshots out (extra seeds and ablations: their Figure 4 "
                        "quantities are in the history)")

    p = sub.add_parser("sweep", help="train recipes x seeds as independent jobs on dask.distributed")
    p.add_argument("--recipes", nargs="+", required=True,
                   help="'headline' (the shipped student's recipe) and/or ablation names (cabra_models.recipes)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--root", type=Path, required=True, help="sweep folder (one subfolder per job)")
    p.add_argument("--engine", choices=("local", "none"), default="local",
                   help="local: a LocalCluster of single-threaded workers; none: one job after another here")
    p.add_argument("--workers", type=int, default=2)

    sub.add_parser("ablations", help="the held-out table of the shipped student and the shipped ablations")

    p = sub.add_parser("transfer", help="compositional transfer of the frozen teacher and student to the "
                                        "two-petal and butterfly targets (Figures 6, S1, S4)")
    p.add_argument("--out", type=Path, default=DATA_DIR / "transfer" / "transfer.nc",
                   help="netCDF file of the results (default: the shipped data/transfer/transfer.nc)")
    p.add_argument("--teacher", type=Path, default=None, help="a teacher training checkpoint (default: shipped)")
    p.add_argument("--student", type=Path, default=None,
                   help="a student training checkpoint or a shipped student's folder (default: the shipped student)")
    p.add_argument("--student-name", default="student",
                   help="the student's label in the results' network dimension (default: student), e.g. seed1")
    p.add_argument("--networks", nargs="+", choices=("teacher", "student"), default=["teacher", "student"])
    p.add_argument("--targets", nargs="+", choices=("two_petal", "butterfly"), default=["two_petal", "butterfly"])
    p.add_argument("--variants", nargs="+", choices=("soft", "hard"), default=["soft", "hard"])
    p.add_argument("--seeds", type=int, default=5, help="initialisation seeds 0 .. n-1 (default 5)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--print-only", action="store_true", help="run nothing: print the table of the results in --out")
    p.add_argument("--append", action="store_true",
                   help="merge into the results already in --out (same settings and networks; these runs replace "
                        "any of the same network, target and variant), to build the set in parts")
    p.add_argument("--replace", action="store_true",
                   help="with --append: first drop every run in --out of the networks run now (a re-shipped "
                        "network, whose weights no longer match its old runs)")
    add_config_flags(p, TransferConfig)
    return parser


# ---------------------------------------------------------------------- commands
def _teacher_from(path: Path | None):
    from cabra_models.shipped import load_teacher
    from cabra_models.training.teacher import load_teacher_checkpoint

    return load_teacher_checkpoint(path) if path else load_teacher()


def _student_from(path: Path | None):
    """The shipped student, a shipped student's folder (``data/student/seeds/seed1``) or a training checkpoint."""
    from cabra_models.shipped import load_student
    from cabra_models.training.student import load_student_checkpoint

    if path is None:
        return load_student()
    return load_student(path) if Path(path).is_dir() else load_student_checkpoint(path)


def _schedule(parser, args, train_cls, kind: str):
    """The training config from the flags; with ``--resume``, the stored one updated by them
    (None when nothing changes it)."""
    from cabra_models.checkpoint import load_checkpoint

    given = config_values(train_cls, args)
    ckpt = args.out / "checkpoint.pt"
    if args.resume and ckpt.exists():
        if not given:
            return None
        stored = load_checkpoint(ckpt, kind=kind)["train_config"]
        base = dataclasses.asdict(train_cls.from_stored(stored))
        return _build(parser, train_cls, {**base, **given})
    return _build(parser, train_cls, given)


def _train(parser, args) -> int:
    from cabra_models.training.loop import NonFiniteLoss

    resuming = args.resume and (args.out / "checkpoint.pt").exists()
    try:
        if args.command == "train-teacher":
            from cabra_models.training.teacher import TeacherTrainConfig, train_teacher

            train_teacher(args.out, train_config=_schedule(parser, args, TeacherTrainConfig, "teacher"),
                          resume=args.resume, progress=not args.quiet, stop_after=args.stop_after)
        else:
            from cabra_models.student import StudentConfig
            from cabra_models.training.student import StudentTrainConfig, train_student

            model_flags = config_values(StudentConfig, args, "model-")
            if resuming and model_flags:
                parser.error(f"a resumed run keeps its model: drop {sorted('--model-' + k.replace('_', '-') for k in model_flags)}")
            train_config = _schedule(parser, args, StudentTrainConfig, "student")
            model_config = None if resuming else _build(parser, StudentConfig, model_flags)
            if not resuming and train_config is None:
                train_config = StudentTrainConfig()
            train_student(args.out, None if resuming else _teacher_from(args.teacher), model_config=model_config,
                          train_config=train_config, resume=args.resume, progress=not args.quiet,
                          stop_after=args.stop_after)
    except NonFiniteLoss as err:
        print(f"stopped: {err}", file=sys.stderr)
        return 3
    return 0


def _print_teacher(ev: dict[str, dict[str, float]]) -> None:
    import numpy as np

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


def _eval_student(args) -> int:
    from cabra_models.evaluate import evaluate_student, forced_codes
    from cabra_models.rollout import record_demonstrations
    from cabra_models.shipped import load_student
    from cabra_models.tasks import DELAYS, direction_grid
    from cabra_models.training.student import load_demonstrations, load_student_checkpoint

    student = load_student_checkpoint(args.checkpoint) if args.checkpoint else load_student()
    stored = args.checkpoint.parent / "demonstrations.pt" if args.checkpoint else None
    if args.teacher is None and stored is not None and stored.exists():
        heldout = load_demonstrations(stored)["heldout"]
    else:
        heldout = record_demonstrations(_teacher_from(args.teacher), delays=DELAYS,
                                        directions=direction_grid("test"), seed=1)
    ev = evaluate_student(student, heldout)
    _print_student(ev)
    if args.compare_shipped:
        from cabra_models.shipped import STUDENT_DIR, shipped_info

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


def _print_differences(ours: dict[str, float], shipped: dict[str, float]) -> None:
    print(f"\n{'task':<16} {'ours - shipped (m)':>20}")
    diffs = {t: ours[t] - shipped[t] for t in ours}
    for task, d in diffs.items():
        print(f"{task:<16} {d:>20.2e}")
    print(f"{'largest |diff|':<16} {max(abs(d) for d in diffs.values()):>20.2e}")


def _transfer(parser, args, argv: list[str]) -> int:
    import time

    from cabra_models.runtime import torch_settings
    from cabra_models.transfer import TransferConfig, run_transfer, save_transfer

    if args.print_only:
        from cabra_models.transfer import load_transfer

        _print_transfer(load_transfer(args.out))
        return 0
    config = _build(parser, TransferConfig, config_values(TransferConfig, args))
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    if args.student_name == "teacher" or not args.student_name:
        parser.error(f"--student-name must be a non-empty label other than 'teacher', got {args.student_name!r}")
    networks = {}
    if "teacher" in args.networks:
        networks["teacher"] = _teacher_from(args.teacher)
    if "student" in args.networks:
        networks[args.student_name] = _student_from(args.student)
    previous = _appending_to(parser, args, config, networks)
    code_pairs = None
    if config.init == "composed" and "student" in args.networks:
        if args.student is not None:
            parser.error("--init composed takes the shipped student's natural code pairs; drop --student")
        from cabra_models.shipped import STUDENT_DIR, shipped_info

        code_pairs = {t: v["code_pair"] for t, v in shipped_info(STUDENT_DIR)["evaluation"]["tasks"].items()}
    start = time.perf_counter()
    with torch_settings(threads=args.threads):
        ds = run_transfer(networks, targets=args.targets, variants=args.variants, seeds=range(args.seeds),
                          config=config, progress=not args.quiet, code_pairs=code_pairs)
    ds.attrs["wall_seconds"] = round(time.perf_counter() - start, 1)
    ds.attrs["command"] = "python -m cabra_models " + " ".join(argv)
    if previous is not None:
        from cabra_models.transfer import merge_transfer

        ds = merge_transfer(previous, ds)
    print(save_transfer(ds, args.out))
    _print_transfer(ds)
    return 0


def transfer_command_networks(command: str) -> set[str]:
    """The network labels a recorded ``python -m cabra_models transfer ...`` command ran, read with
    this CLI's own parser (defaults included); an empty set for anything it cannot read.

    >>> sorted(transfer_command_networks("python -m cabra_models transfer --networks student --student-name seed1"))
    ['seed1']
    >>> sorted(transfer_command_networks("python -m cabra_models transfer --targets butterfly"))
    ['student', 'teacher']
    """
    words = command.split()
    if "transfer" not in words:
        return set()
    try:
        args, _ = _parser().parse_known_args(words[words.index("transfer"):])
    except SystemExit:  # argparse's way of refusing, e.g. a choice this version no longer has
        return set()
    return {args.student_name if n == "student" else n for n in args.networks}


def _appending_to(parser, args, config, networks):
    """The results in --out that this run will be merged into (None: nothing to merge), checked
    before anything runs, so that a long run is never made only to be refused at the merge."""
    from cabra_models.transfer import drop_networks, load_transfer, merge_conflict, run_identity

    if args.replace and not args.append:
        parser.error("--replace drops runs from the results in --out: it needs --append")
    if not (args.append and args.out.exists()):
        return None
    previous = load_transfer(args.out)
    if args.replace:
        if set(previous.network.values.tolist()) <= set(networks):
            return None
        previous = drop_networks(previous, networks)
    conflict = merge_conflict(previous.attrs, run_identity(networks, range(args.seeds), config))
    if conflict:
        parser.error(f"--append: the results in {args.out} cannot take these runs: {conflict}"
                     + (" (add --replace)" if "re-shipped" in conflict else ""))
    return previous


def _print_transfer(ds) -> None:
    from cabra_models.transfer import summarise

    table = summarise(ds)
    nets = ds.network.values.tolist()
    print(f"\nhand L1 (m), mean +- std over {ds.sizes['seed']} seeds (final, last50, best: whole trial; "
          f"movement: the final policy over the movement only)")
    head = f"{'target':<10} {'variant':<8} {'metric':<8}" + "".join(f" {n:>17}" for n in nets)
    print(head + (f" {'teacher/student':>16}" if len(nets) == 2 else ""))
    for (target, variant), entry in table.items():
        for metric in (("final", "movement") if variant == "soft" else ("final", "last50", "best", "movement")):
            row = entry[metric]
            line = f"{target:<10} {variant:<8} {metric:<8}" + "".join(
                f" {row[n][0]:>8.4f} +- {row[n][1]:.4f}" if n in row else f" {'-':>17}" for n in nets)
            print(line + (f" {row['ratio']:>16.2f}" if "ratio" in row else ""))
    sec = ds["seconds_per_step"]
    print(f"\nseconds per optimisation step ({ds.sizes['seed']} seeds as one batch):")
    for n in nets:
        per = {f"{t}/{v}": float(sec.sel(network=n, target=t, variant=v)) for t in ds.target.values.tolist()
               for v in ds.variant.values.tolist()}
        print(f"  {n}: " + ", ".join(f"{k} {x:.3f}" for k, x in per.items() if not math.isnan(x)))
    parts = json.loads(ds.attrs["parts"]) if "parts" in ds.attrs else [ds.attrs]
    for part in parts:
        if "wall_seconds" in part:
            print(f"wall time {part['wall_seconds']:.0f} s: {part.get('command', '')}")


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")
    if args.command in ("train-teacher", "train-student"):
        return _train(parser, args)
    if args.command == "eval-teacher":
        from cabra_models.evaluate import evaluate_teacher

        ev = evaluate_teacher(_teacher_from(args.checkpoint))
        _print_teacher(ev)
        if args.compare_shipped:
            from cabra_models.shipped import TEACHER_DIR, shipped_info

            shipped = shipped_info(TEACHER_DIR)["evaluation"]
            _print_differences({t: v["whole"] for t, v in ev.items()}, {t: v["whole"] for t, v in shipped.items()})
        return 0
    if args.command == "eval-student":
        return _eval_student(args)
    if args.command == "ship-teacher":
        from cabra_models.shipped import ship_teacher

        print(ship_teacher(args.checkpoint, args.dest))
        return 0
    if args.command == "transfer":
        return _transfer(parser, args, list(sys.argv[1:] if argv is None else argv))
    if args.command == "ship-student":
        from cabra_models.shipped import ship_student

        from cabra_models.runtime import torch_settings

        with torch_settings(threads=args.threads):  # two ship commands side by side must not oversubscribe
            print(ship_student(args.checkpoint, args.dest, half=args.half, snapshots=not args.no_snapshots))
        return 0
    if args.command == "sweep":
        return _sweep(parser, args)
    if args.command == "ablations":
        _print_ablations()
        return 0
    return 2


def _sweep(parser, args) -> int:
    from cabra_models import recipes, sweep

    try:
        jobs = recipes.jobs(args.recipes, seeds=args.seeds)
    except KeyError as err:
        parser.error(str(err.args[0]))
    report = sweep.run_sweep(jobs, args.root, engine=None if args.engine == "none" else "local",
                             n_workers=args.workers, progress=not args.quiet)
    print(report.summary())
    if report.finished:
        print(sweep.gather(args.root).to_dataframe().drop(columns="config_json").round(4).to_string())
    return 1 if report.failed else 0


def _print_ablations() -> None:
    """Held-out hand L1 per task of the shipped student and every shipped ablation (from config.json),
    and their soft transfer (final hand L1, mean over the initialisation seeds) where it was run."""
    from cabra_models.checkpoint import weights_hash
    from cabra_models.recipes import ABLATIONS
    from cabra_models.shipped import (ABLATIONS_DIR, DATA_DIR, STUDENT_DIR, ablation_names, load_ablation, load_student,
                                      load_teacher, shipped_info)
    from cabra_models.tasks import FULL_TASKS
    from cabra_models.transfer import TRANSFER_FILE, load_transfer, summarise

    rows = {"shipped (headline)": shipped_info(STUDENT_DIR)}
    rows.update({name: shipped_info(ABLATIONS_DIR / name) for name in ablation_names()})
    loaders = {"shipped (headline)": load_student, "teacher": load_teacher,
               **{name: (lambda n=name: load_ablation(n)) for name in ablation_names()}}
    transfer: dict[str, dict] = {}
    stale: set[str] = set()  # transfer runs made with other weights than the ones shipped now
    for path, rename in ((TRANSFER_FILE, {"student": "shipped (headline)", "teacher": "teacher"}),
                         (DATA_DIR / "transfer" / "ablations.nc", {})):
        if path.exists():
            ds = load_transfer(path)
            for net in ds.network.values.tolist():
                name = rename.get(net, net)
                if name in loaders and ds.attrs.get(f"weights_hash_{net}") != weights_hash(loaders[name]()):
                    stale.add(name)
            for (target, variant), entry in summarise(ds).items():
                if variant == "soft":
                    for net, (mean, _) in ((k, v) for k, v in entry["final"].items() if k != "ratio"):
                        transfer.setdefault(rename.get(net, net), {})[target] = mean
    head = " ".join(f"{t:>14}" for t in FULL_TASKS)
    print(f"{'student':<20} {head} {'mean':>8} {'worst':>8}   {'two-petal':>9} {'butterfly':>9}")

    def cell(name, t):
        if t not in transfer.get(name, {}):
            return f"{'-':>9}"
        return f"{'stale':>9}" if name in stale else f"{transfer[name][t]:>9.4f}"

    for name, info in rows.items():
        ev = info["evaluation"]
        print(f"{name:<20} " + " ".join(f"{ev['tasks'][t]['hand_l1']:>14.4f}" for t in FULL_TASKS)
              + f" {ev['mean']:>8.4f} {ev['worst']:>8.4f}   {cell(name, 'two_petal')} {cell(name, 'butterfly')}")
    from cabra_models.evaluate import shipped_task_blind_floor

    floor = shipped_task_blind_floor()["tasks"]
    print(f"{'task-blind floor':<20} " + " ".join(f"{floor[t]:>14.4f}" for t in FULL_TASKS)
          + f" {sum(floor.values()) / len(floor):>8.4f} {max(floor.values()):>8.4f}")
    if "teacher" in transfer:
        print(f"{'teacher':<20} {'':>{len(head)}} {'':>8} {'':>8}   {cell('teacher', 'two_petal')} "
              f"{cell('teacher', 'butterfly')}")
    print("held-out hand L1 (m) to the teacher, 32 test directions x 3 delays; transfer: soft policy, final "
          "hand L1 (m), mean of 5 initialisation seeds; '-': not run; task-blind floor: the best movement that "
          "ignores the task (the decoder never reads the rule)")
    for name in sorted(stale):
        print(f"stale: {name}'s transfer runs were made with other weights than the ones shipped now; rerun them "
              f"with python -m cabra_models transfer ... --append --replace")
    missing = sorted(set(ABLATIONS) - set(ablation_names()))
    if missing:
        print(f"not shipped yet: {', '.join(missing)} (python -m cabra_models sweep --recipes {' '.join(missing)} ...)")
