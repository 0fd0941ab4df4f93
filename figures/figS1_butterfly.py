r"""Figure S1 (``fig:butterfly``): butterfly transfer, soft policy (600 optimisation steps).

The protocol of Figure 6 (:mod:`figures.fig6_transfer`, which holds the panels) on the butterfly
target: Figure-8 extension, clockwise retraction, Figure-8-inverse extension, counter-clockwise
retraction, 50 steps each; Adam lr 0.1 for 600 steps. Panels A (target, one colour per segment),
B (hand L1 per step, seeds thin, mean thick), C (final paths, teacher on top, student below),
D (final policies). Reads the shipped ``data/transfer/transfer.nc``
(``python -m cabra_models transfer``); the choices where the paper is silent are Figure 6's.

Examples
--------
>>> [n.paper_id for n in numbers(prepare(cache_dir=None))][:3]
['transfer_butterfly_teacher', 'transfer_butterfly_student', 'butterfly_gap_ratio']
"""

from __future__ import annotations

from pathlib import Path

from figures.fig6_transfer import (
    TRANSFER_FILE,
    TransferFigureData,
    draw,
    load_transfer_figure,
    transfer_numbers,
)
from figures.numbers import Number
from figures.paths import CACHE_DIR

__all__ = ["draw", "numbers", "prepare"]

NAME = "figS1"


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False,
            path: Path = TRANSFER_FILE) -> TransferFigureData:
    """Figure S1's data: the butterfly, soft-policy runs of the shipped transfer dataset (cached)."""
    return load_transfer_figure(NAME, "butterfly", "soft", cache_dir, refresh, path)


def numbers(data: TransferFigureData) -> list[Number]:
    """Butterfly soft transfer: each network's final L1 (the paper's 0.058 and 0.011), the ratio (~5),
    and how mixed each policy is."""
    return transfer_numbers(data, NAME, {"teacher_final": "transfer_butterfly_teacher",
                                         "student_final": "transfer_butterfly_student",
                                         "ratio_final": "butterfly_gap_ratio"})
