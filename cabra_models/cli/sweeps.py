"""``sweep`` (recipes x seeds as independent jobs) and ``ablations`` (the table of every shipped student)."""
from __future__ import annotations

import argparse
from pathlib import Path

from cabra_models.release.ablation_report import ablation_table, format_ablation_table
from cabra_models.training import recipes, sweep

__all__ = ["add_parsers", "COMMANDS"]


def add_parsers(sub, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("sweep", help="train recipes x seeds as independent jobs on dask.distributed", parents=[common])
    p.add_argument("--recipes", nargs="+", required=True,
                   help="'headline' (the shipped student's recipe), ablation and fine-tune names (cabra_models.training.recipes)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--root", type=Path, required=True, help="sweep folder (one subfolder per job)")
    p.add_argument("--engine", choices=("local", "none"), default="local",
                   help="local: a LocalCluster of single-threaded workers; none: one job after another here")
    p.add_argument("--workers", type=int, default=2)
    sub.add_parser("ablations", help="the held-out table of the shipped student and the shipped ablations",
                   parents=[common])


def run_sweep(parser, args, argv) -> int:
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


def run_ablations(parser, args, argv) -> int:
    print(format_ablation_table(ablation_table()))
    return 0


COMMANDS = {"sweep": run_sweep, "ablations": run_ablations}
