"""``sweep`` (recipes x seeds as independent jobs) and ``ablations`` (the table of every shipped student)."""
from __future__ import annotations

import argparse
from pathlib import Path

from cabra_models.experiments.evaluate import shipped_task_blind_floor
from cabra_models.experiments.transfer import TRANSFER_FILE, load_transfer, summarise
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.persistence.zoo import (
    ABLATIONS_DIR,
    DATA_DIR,
    STUDENT_DIR,
    ablation_names,
    load_ablation,
    load_student,
    load_teacher,
    shipped_info,
)
from cabra_models.plant.tasks import FULL_TASKS
from cabra_models.training import recipes, sweep
from cabra_models.training.recipes import ABLATIONS

__all__ = ["add_parsers", "COMMANDS", "print_ablations"]


def add_parsers(sub, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("sweep", help="train recipes x seeds as independent jobs on dask.distributed", parents=[common])
    p.add_argument("--recipes", nargs="+", required=True,
                   help="'headline' (the shipped student's recipe) and/or ablation names (cabra_models.training.recipes)")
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


def print_ablations() -> None:
    """Held-out hand L1 per task of the shipped student and every shipped ablation (from config.json),
    and their soft transfer (final hand L1, mean over the initialisation seeds) where it was run."""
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


def run_ablations(parser, args, argv) -> int:
    print_ablations()
    return 0


COMMANDS = {"sweep": run_sweep, "ablations": run_ablations}
