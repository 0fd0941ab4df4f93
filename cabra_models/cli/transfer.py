"""``transfer``: compositional transfer of frozen networks, merged into a results file in parts."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from cabra_models.cli.flags import add_config_flags, build_config, config_values
from cabra_models.cli.models import student_from, teacher_from
from cabra_models.experiments.transfer import (
    TRANSFER_FILE,
    TransferConfig,
    drop_networks,
    format_transfer_report,
    load_transfer,
    merge_conflict,
    merge_transfer,
    run_identity,
    run_transfer,
    save_transfer,
)
from cabra_models.persistence.zoo import STUDENT_DIR, shipped_info
from cabra_models.runtime import torch_settings

__all__ = ["add_parsers", "COMMANDS"]

DEFAULT_OUT = Path("out") / "transfer.nc"


def add_parsers(sub, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("transfer", help="compositional transfer of the frozen teacher and student to the "
                                        "two-petal and butterfly targets (Figures 6, S1, S4)", parents=[common])
    p.add_argument("--out", type=Path, default=None,
                   help=f"netCDF file of the results (default: {DEFAULT_OUT}; the shipped results are "
                        "data/transfer/transfer.nc, written only when named)")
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
    p.add_argument("--overwrite", action="store_true", help="replace the results in --out with these runs")
    p.add_argument("--replace", action="store_true",
                   help="with --append: first drop every run in --out of the networks run now (a re-shipped "
                        "network, whose weights no longer match its old runs)")
    add_config_flags(p, TransferConfig)


def run(parser, args, argv: list[str]) -> int:
    if args.print_only:
        print(format_transfer_report(load_transfer(args.out)))
        return 0
    config = build_config(parser, TransferConfig, config_values(TransferConfig, args))
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    if args.student_name == "teacher" or not args.student_name:
        parser.error(f"--student-name must be a non-empty label other than 'teacher', got {args.student_name!r}")
    networks = {}
    if "teacher" in args.networks:
        networks["teacher"] = teacher_from(args.teacher)
    if "student" in args.networks:
        networks[args.student_name] = student_from(args.student)
    if args.out.exists() and not (args.append or args.overwrite):
        parser.error(f"{args.out} holds transfer results: add --append to merge these runs into them, or "
                     f"--overwrite to replace them")
    previous = _appending_to(parser, args, config, networks)
    code_pairs = None
    if config.init == "composed" and "student" in args.networks:
        if args.student is not None:
            parser.error("--init composed takes the shipped student's natural code pairs; drop --student")
        code_pairs = {t: v["code_pair"] for t, v in shipped_info(STUDENT_DIR)["evaluation"]["tasks"].items()}
    start = time.perf_counter()
    with torch_settings(threads=args.threads):
        ds = run_transfer(networks, targets=args.targets, variants=args.variants, seeds=range(args.seeds),
                          config=config, progress=not args.quiet, code_pairs=code_pairs)
    ds.attrs["wall_seconds"] = round(time.perf_counter() - start, 1)
    ds.attrs["command"] = "python -m cabra_models " + " ".join(argv)
    if previous is not None:
        ds = merge_transfer(previous, ds)
    print(save_transfer(ds, args.out))
    print(format_transfer_report(ds))
    return 0


def _appending_to(parser, args, config, networks):
    """The results in --out that this run will be merged into (None: nothing to merge), checked
    before anything runs, so that a long run is never made only to be refused at the merge."""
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


def _run(parser, args, argv) -> int:
    if args.out is None:
        args.out = TRANSFER_FILE if args.print_only else DEFAULT_OUT
    return run(parser, args, argv)


COMMANDS = {"transfer": _run}
