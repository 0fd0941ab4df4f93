r"""How long Figure 5 takes from cached rollouts: ``python -m figures.fig5_bench``.

Loads Figure 5's rollouts (:func:`figures.fig5_analysis.rollouts`, rolled out and cached on the
first run), recomputes its matrices without the figure cache (``prepare(use_cache=False)``), draws
and saves the figure to a temporary folder, and prints the wall time of each part (the overlaps,
each network's DSA, the bootstrap, drawing) on this machine.

Examples
--------
>>> print(timing_line(0.5, {"overlap_teacher": 0.2, "dsa_teacher": 2.0}, 3.0, 1.0, 4.5))
Figure 5 from cached rollouts: load 0.5 s; overlap_teacher 0.2 s, dsa_teacher 2.0 s; prepare total 3.0 s; draw + save 1.0 s; all 4.5 s
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

from figures import style
from figures.fig5_dsa_metric import DSA_METRIC_FILE
from figures.fig5_dsa_subspaces import Fig5Config, draw, prepare, rollouts
from figures.paths import CACHE_DIR

__all__ = ["main", "timing_line"]


def timing_line(loaded: float, timings: dict[str, float], computed: float, drawn: float, total: float) -> str:
    """The one line the command prints (seconds of each part).

    Examples
    --------
    >>> timing_line(1.0, {"dsa_student": 2.0}, 2.0, 3.0, 6.0).split("; ")[-1]
    'all 6.0 s'
    """
    return (f"Figure 5 from cached rollouts: load {loaded:.1f} s; "
            + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items())
            + f"; prepare total {computed:.1f} s; draw + save {drawn:.1f} s; all {total:.1f} s")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m figures.fig5_bench``: time ``prepare()`` (the matrices recomputed) and ``draw()``."""
    p = argparse.ArgumentParser(prog="python -m figures.fig5_bench",
                                description="Time Figure 5 from cached rollouts (the matrices recomputed).")
    p.add_argument("--cache", type=Path, default=CACHE_DIR, help="cache folder (rollouts)")
    p.add_argument("--dsa-metric-file", type=Path, default=DSA_METRIC_FILE)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    logging.getLogger("figures").setLevel(logging.INFO)
    config = Fig5Config()
    t0 = time.perf_counter()
    teacher, student = rollouts(config, args.cache)
    loaded = time.perf_counter() - t0
    t1 = time.perf_counter()
    data = prepare(args.cache, config=config, use_cache=False, inputs=(teacher, student),
                   dsa_metric_path=args.dsa_metric_file)
    computed = time.perf_counter() - t1
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        style.save(draw(data), Path(tmp), "fig5", ("png", "pdf"))
    drawn = time.perf_counter() - t1
    sys.stdout.write(timing_line(loaded, data.timings, computed, drawn, time.perf_counter() - t0) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
