"""The ablation report: what every shipped student reaches, side by side.

Held-out hand L1 per task of the shipped headline student and of every shipped ablation (from
each folder's ``config.json``), the task-blind floor beside them, and their soft transfer (final
hand L1, mean over the initialisation seeds) where it was run: the shipped results
(:data:`~cabra_models.experiments.transfer.TRANSFER_FILE`, its ``student`` as the headline and its
``teacher``) and the ablations' (:data:`~cabra_models.experiments.transfer.ABLATION_TRANSFER_FILE`,
network = the ablation's name). A transfer run made with other weights than the ones shipped now
is reported stale, not as a number. ``python -m cabra_models ablations`` prints
``format_ablation_table(ablation_table())``.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from cabra_models.experiments.evaluate import shipped_task_blind_floor
from cabra_models.experiments.transfer import ABLATION_TRANSFER_FILE, TRANSFER_FILE, load_transfer, summarise
from cabra_models.persistence.checkpoint import weights_hash
from cabra_models.persistence.zoo import (
    ABLATIONS_DIR,
    STUDENT_DIR,
    ablation_names,
    load_ablation,
    load_student,
    load_teacher,
    shipped_info,
)
from cabra_models.plant.tasks import FULL_TASKS
from cabra_models.training.recipes import ABLATIONS

__all__ = ["HEADLINE", "AblationTable", "ablation_table", "format_ablation_table"]

#: the shipped headline student's row label
HEADLINE = "shipped (headline)"


@dataclass(frozen=True)
class AblationTable:
    """The numbers of the ablation report."""

    evaluation: dict[str, dict]  # student -> its shipped evaluation: {"tasks": {task: {"hand_l1": ...}}, "mean", "worst"}
    transfer: dict[str, dict[str, float]]  # network -> target -> soft transfer's final hand L1, mean over seeds
    stale: frozenset[str]  # networks whose transfer runs were made with other weights than the ones shipped now
    floor: dict[str, float]  # task -> the task-blind floor's hand L1
    missing: tuple[str, ...]  # ablation recipes (cabra_models.training.recipes.ABLATIONS) not shipped yet


def ablation_table(*, shipped: str | Path = TRANSFER_FILE,
                   ablations: str | Path = ABLATION_TRANSFER_FILE) -> AblationTable:
    """The report's numbers from what ships: every shipped student's evaluation, the task-blind floor
    (about 4 s), and the soft transfer runs in ``shipped`` (teacher and headline student) and
    ``ablations`` (network = ablation name), each file read where it exists; each network with
    transfer runs is loaded to compare its weights' hash with the one its runs recorded.

    Example
    -------
    >>> table = ablation_table(ablations="no-such-file.nc")   # only the shipped teacher and student ran
    >>> sorted(table.transfer), sorted(table.transfer["teacher"])
    (['shipped (headline)', 'teacher'], ['butterfly', 'two_petal'])
    """
    evaluation = {HEADLINE: shipped_info(STUDENT_DIR)["evaluation"]}
    evaluation.update({name: shipped_info(ABLATIONS_DIR / name)["evaluation"] for name in ablation_names()})
    loaders = {HEADLINE: load_student, "teacher": load_teacher,
               **{name: (lambda n=name: load_ablation(n)) for name in ablation_names()}}
    transfer: dict[str, dict[str, float]] = {}
    stale: set[str] = set()
    files: Mapping[Path, Mapping[str, str]] = {Path(shipped): {"student": HEADLINE, "teacher": "teacher"},
                                               Path(ablations): {}}
    for path, rename in files.items():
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
    return AblationTable(evaluation=evaluation, transfer=transfer, stale=frozenset(stale),
                         floor=shipped_task_blind_floor()["tasks"],
                         missing=tuple(sorted(set(ABLATIONS) - set(ablation_names()))))


def format_ablation_table(table: AblationTable) -> str:
    """The report as text: one row per student (hand L1 per task, mean, worst, two-petal and butterfly
    transfer), the task-blind floor, the teacher's transfer, a legend, and a line for each stale
    network and for the ablations not shipped yet.

    Example
    -------
    >>> ev = {"tasks": {t: {"hand_l1": 0.005} for t in FULL_TASKS}, "mean": 0.005, "worst": 0.005}
    >>> table = AblationTable({"mine": ev}, {"mine": {"two_petal": 0.01}}, frozenset(),
    ...                       {t: 0.05 for t in FULL_TASKS}, ())
    >>> format_ablation_table(table).splitlines()[1].split()[-4:]   # mean, worst, two-petal, butterfly
    ['0.0050', '0.0050', '0.0100', '-']
    """
    transfer, stale = table.transfer, table.stale
    head = " ".join(f"{t:>14}" for t in FULL_TASKS)
    lines = [f"{'student':<20} {head} {'mean':>8} {'worst':>8}   {'two-petal':>9} {'butterfly':>9}"]

    def cell(name, t):
        if t not in transfer.get(name, {}):
            return f"{'-':>9}"
        return f"{'stale':>9}" if name in stale else f"{transfer[name][t]:>9.4f}"

    for name, ev in table.evaluation.items():
        lines.append(f"{name:<20} " + " ".join(f"{ev['tasks'][t]['hand_l1']:>14.4f}" for t in FULL_TASKS)
                     + f" {ev['mean']:>8.4f} {ev['worst']:>8.4f}   {cell(name, 'two_petal')} {cell(name, 'butterfly')}")
    floor = table.floor
    lines.append(f"{'task-blind floor':<20} " + " ".join(f"{floor[t]:>14.4f}" for t in FULL_TASKS)
                 + f" {sum(floor.values()) / len(floor):>8.4f} {max(floor.values()):>8.4f}")
    if "teacher" in transfer:
        lines.append(f"{'teacher':<20} {'':>{len(head)}} {'':>8} {'':>8}   {cell('teacher', 'two_petal')} "
                     f"{cell('teacher', 'butterfly')}")
    lines.append("held-out hand L1 (m) to the teacher, 32 test directions x 3 delays; transfer: soft policy, final "
                 "hand L1 (m), mean of 5 initialisation seeds; '-': not run; task-blind floor: the best movement that "
                 "ignores the task (the decoder never reads the rule)")
    for name in sorted(stale):
        lines.append(f"stale: {name}'s transfer runs were made with other weights than the ones shipped now; rerun "
                     f"them with python -m cabra_models transfer ... --append --replace")
    if table.missing:
        lines.append(f"not shipped yet: {', '.join(table.missing)} (python -m cabra_models sweep --recipes "
                     f"{' '.join(table.missing)} ...)")
    return "\n".join(lines)
