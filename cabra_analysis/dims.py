"""Dimension names used across :mod:`cabra_analysis`, in one place.

Every labelled array in cabra uses these names; import the constants instead of
typing the strings, so that a renamed dimension is renamed everywhere.

Example
-------
>>> from cabra_analysis import dims
>>> dims.TASK, dims.UNIT
('task', 'unit')
"""

from __future__ import annotations

__all__ = [
    "TASK",
    "CONDITION",
    "REPEAT",
    "TIME",
    "UNIT",
    "MUSCLE",
    "XY",
    "INPUT",
    "CODE",
    "TRIAL",
    "BOOTSTRAP",
    "SHUFFLE",
    "PC",
    "MODE",
    "OTHER_SUFFIX",
    "other",
]

TASK = "task"  #: task (rule) of a rollout, coordinate: task names
CONDITION = "condition"  #: reach condition, coordinate ``direction`` in radians
REPEAT = "repeat"  #: repeated trials of one task and condition (noise seeds)
TIME = "time"  #: time step, coordinate: seconds
UNIT = "unit"  #: hidden unit of a recurrent network (or a reduced feature)
MUSCLE = "muscle"  #: muscle of the arm, coordinate: muscle names
XY = "xy"  #: Cartesian coordinate of the hand and target, ``["x", "y"]``
INPUT = "input"  #: network input channel
CODE = "code"  #: adapter / option code of the student
TRIAL = "trial"  #: trials stacked from several dims (e.g. condition x repeat)
BOOTSTRAP = "bootstrap"  #: bootstrap resample index
SHUFFLE = "shuffle"  #: random-baseline sample index
PC = "pc"  #: principal component index
MODE = "mode"  #: coordinate of a fitted DSA operator (right-singular-vector index)

OTHER_SUFFIX = "_other"


def other(dim: str) -> str:
    """Name of the second axis of a pairwise matrix over ``dim``.

    Parameters
    ----------
    dim : str
        Dimension the pairs are taken over.

    Returns
    -------
    str
        ``dim + "_other"``.

    Example
    -------
    >>> other("task")
    'task_other'
    """
    return f"{dim}{OTHER_SUFFIX}"
