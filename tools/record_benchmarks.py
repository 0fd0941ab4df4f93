"""Run every benchmark command and keep what each printed, for the Performance page.

Each benchmark runs in a fresh process of its own, one after the other, and its output (the
machine line first, the load warning where there was one) is written to ``DIR/<name>.txt`` as it
printed it; ``docs/performance.md`` shows those files beside the table of what each line
measures. Run it on idle cores: a benchmark timed beside other work says so in its second line::

    python tools/record_benchmarks.py docs/benchmarks              # all of them (about 15 minutes)
    python tools/record_benchmarks.py docs/benchmarks dsa student  # some

The benchmarks against references (motornet, dsa-metric) need the ``bench`` extra.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cabra_analysis.files import atomic_write_text  # noqa: E402

#: name -> the command (run as ``python -m ...``) whose output the page shows
BENCHMARKS = {
    "plant": ["cabra_models.bench", "plant"],
    "teacher": ["cabra_models.bench", "teacher"],
    "student": ["cabra_models.bench", "student"],
    "adapters": ["cabra_models.bench", "adapters"],
    "ops": ["cabra_models.bench", "ops"],
    "sweep": ["cabra_models.bench", "sweep"],
    "dsa": ["cabra_analysis.bench"],
    "fig5": ["figures.fig5_bench"],
}


def record(name: str, dest: Path) -> Path:
    """Run benchmark ``name`` and write its output, under the command that printed it, to ``dest``."""
    command = [sys.executable, "-m", *BENCHMARKS[name]]
    t0 = time.perf_counter()
    run = subprocess.run(command, cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(command[1:])} failed (exit {run.returncode}):\n{run.stderr[-3000:]}")
    text = f"$ python -m {' '.join(BENCHMARKS[name])}\n{run.stdout.rstrip()}\n"
    path = dest / f"{name}.txt"
    atomic_write_text(path, text)
    print(f"{name}: {time.perf_counter() - t0:.0f} s -> {path}", flush=True)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python tools/record_benchmarks.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("dest", type=Path, help="folder for the outputs (docs/benchmarks for the page)")
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"benchmarks to run (default: all of {', '.join(BENCHMARKS)})")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.names) - set(BENCHMARKS))
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(unknown)}: expected some of {', '.join(BENCHMARKS)}")
    args.dest.mkdir(parents=True, exist_ok=True)
    for name in args.names or BENCHMARKS:
        record(name, args.dest)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
