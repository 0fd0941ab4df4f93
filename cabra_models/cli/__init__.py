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
``out/transfer.nc`` and prints teacher vs student; the shipped results are rewritten only when
named with ``--out data/transfer/transfer.nc``)::

    python -m cabra_models transfer

Every field of a training config is a flag (``--lr``, ``--eval-every``); the student's model
config takes the prefix ``--model-`` (``--model-diayn 0``). A flag that a command does not have
is refused, and so is a model flag given with ``--resume`` (a resumed run keeps its model).
A command never replaces work unasked: a training over an existing run needs ``--resume`` or
``--overwrite``, ``--resume`` needs a run, and ``transfer`` over a results file needs ``--append``
or ``--overwrite``. Errors are one ``error:`` line saying what to do.

One module per command group: :mod:`~cabra_models.cli.training`, :mod:`~cabra_models.cli.evaluation`,
:mod:`~cabra_models.cli.release`, :mod:`~cabra_models.cli.transfer`, :mod:`~cabra_models.cli.sweeps`;
:mod:`~cabra_models.cli.flags` turns config dataclasses into flags.
"""
from cabra_models.cli.app import main
from cabra_models.cli.flags import add_config_flags, config_values

__all__ = ["add_config_flags", "config_values", "main"]
