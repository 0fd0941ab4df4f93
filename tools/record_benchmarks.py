"""Run every benchmark command and keep what each printed, for the Performance page.

Each benchmark runs in a fresh process of its own, one after the other, and its output (the
machine line first, the load warning where there was one) is written to ``DIR/<name>.txt`` as it
printed it; ``docs/performance.md`` shows those files beside the table of what each line
measures. Run it on idle cores: a benchmark timed beside other work says so in its second line::

    python tools/record_benchmarks.py docs/benchmarks              # all of them (about 15 minutes)
    python tools/record_benchmarks.py docs/benchmarks dsa student  # some
    python tools/record_benchmarks.py docs/benchmarks dsa --skip-dsa-metric   # our DSA alone

The benchmarks against references (motornet, dsa-metric) need the ``bench`` extra.
"""
from __future__ import annotations

import argparse
import os
import re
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
    "dsa": ["cabra_analysis.bench"],  # add --skip-dsa-metric by name: dsa-metric's side takes minutes
    "fig5": ["figures.fig5_bench"],
}


_BAR = re.compile(r"\d+/\d+ \[[\d:<?]+|it/s\]|s/it\]")  # a tqdm line: "n/N [00:05<...", "3.56s/it]"


def _without_progress_bars(text: str) -> str:
    """``text`` less the progress bars' redraws (tqdm's carriage returns and cursor moves)."""
    lines = (part.replace("\x1b[A", "") for line in text.splitlines() for part in line.split("\r"))
    kept = (re.sub(r"^\s{20,}", "", line.rstrip()) for line in lines if line.strip() and not _BAR.search(line))
    return "\n".join(kept)  # (a bar's clearing spaces left before the line that follows it)


def record(name: str, dest: Path, extra: list[str] | None = None) -> Path:
    """Run benchmark ``name`` (with ``extra`` arguments) and write what it printed, stdout and its
    log on stderr in the order they came, under the command, to ``dest/<name>.txt``; no progress
    bars."""
    args = [*BENCHMARKS[name], *(extra or [])]
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True,
                         env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed (exit {run.returncode}):\n{run.stdout[-3000:]}")
    text = f"$ python -m {' '.join(args)}\n{_without_progress_bars(run.stdout)}\n"
    path = dest / f"{name}.txt"
    atomic_write_text(path, text)
    print(f"{name}: {time.perf_counter() - t0:.0f} s -> {path}", flush=True)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python tools/record_benchmarks.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("dest", type=Path, help="folder for the outputs (docs/benchmarks for the page)")
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"benchmarks to run (default: all of {', '.join(BENCHMARKS)})")
    parser.add_argument("--skip-dsa-metric", action="store_true",
                        help="time our DSA alone (dsa-metric's side of the DSA benchmark takes minutes)")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.names) - set(BENCHMARKS))
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(unknown)}: expected some of {', '.join(BENCHMARKS)}")
    args.dest.mkdir(parents=True, exist_ok=True)
    for name in args.names or BENCHMARKS:
        record(name, args.dest, ["--skip-dsa-metric"] if name == "dsa" and args.skip_dsa_metric else None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
