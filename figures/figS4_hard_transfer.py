r"""Figure S4 (``fig:transfer-hard``): hard (straight-through) two-petal transfer.

The protocol of Figure 6 (:mod:`figures.fig6_transfer`, which holds the panels) with each step's
argmax one-hot in the forward pass and the softmax's gradient (tau = 0.5) in the backward, 350
steps. Panel B draws the loss smoothed as the paper does (median filter of window 25, then a
Gaussian of sigma 8, ``scipy.ndimage``, edge mode "nearest"), the raw seed mean faint behind;
panel D the argmax interface per step as applied. Reads the shipped ``data/transfer/transfer.nc``
(``python -m cabra_models transfer``).

Choices where the paper is silent: the last-50 mean and the best step use the raw loss (the
smoothed best is reported beside it); "best" is the minimum over the raw steps 0..350 of each
seed, then averaged over the 5 seeds; the rest as Figure 6.

Examples
--------
>>> [n.paper_id for n in numbers(prepare(cache_dir=None))][:2]
['hard_transfer_teacher_last50', 'hard_transfer_student_last50']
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

NAME = "figS4"


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False,
            path: Path = TRANSFER_FILE) -> TransferFigureData:
    """Figure S4's data: the two-petal, hard-policy runs of the shipped transfer dataset (cached)."""
    return load_transfer_figure(NAME, "two_petal", "hard", cache_dir, refresh, path)


def numbers(data: TransferFigureData) -> list[Number]:
    """Hard two-petal transfer: last-50 mean and best L1 of each network (the paper's 0.040 / 0.018
    and 0.036 / 0.014) and their ratios (2.2, 2.5), plus the smoothed best."""
    out = transfer_numbers(data, NAME, {
        "teacher_last50": "hard_transfer_teacher_last50", "student_last50": "hard_transfer_student_last50",
        "teacher_best": "hard_transfer_teacher_best", "student_best": "hard_transfer_student_best",
        "ratio_last50": "hard_transfer_gap_last50", "ratio_best": "hard_transfer_gap_best",
        "teacher_final": None, "student_final": None})
    for net in data.networks:
        out.append(Number(f"{NAME}_{net}_best_smoothed", NAME, f"hard two-petal, {net}: best of the smoothed curve",
                          data.summary[f"{net}_best_smoothed"], "m", note="median 25 then Gaussian 8, mean over seeds"))
    return out
