"""Render every registered figure and the numbers report: ``python -m figures.make_all``.

For each figure of :data:`figures.registry.FIGURES` (or those named by ``--only``) it runs
``prepare()`` (cached), ``draw()`` and ``numbers()``, writes ``<name>.png`` and ``<name>.pdf``
into ``--out`` (default ``out/figures`` at the repository root), and at the end writes
``numbers.md`` and ``numbers.json`` (ours beside the paper's). A figure whose input is missing is
reported by name, with the missing file and the command that makes it; a figure that fails
otherwise is reported with its traceback; the other figures still render. The exit status is 0
when every selected figure rendered, 1 otherwise (2 for a bad command line).

Examples
--------
>>> import tempfile
>>> main(["--only", "fig1", "--out", tempfile.mkdtemp(), "--cache", tempfile.mkdtemp(), "--quiet"])
0
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from tqdm.auto import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from figures import style
from figures.numbers import Number, build_report, write_report
from figures.paths import CACHE_DIR, OUT_DIR, MissingInput
from figures.registry import FIGURES, FigureSpec, select

__all__ = ["Outcome", "main", "render", "render_all"]

log = logging.getLogger(__name__)


@dataclass
class Outcome:
    """What happened to one figure.

    Attributes
    ----------
    name : str
        Figure name.
    status : str
        ``"rendered"``, ``"missing input"`` or ``"failed"``.
    message : str
        For a missing input: the file and the command; for a failure: the error.
    files : list of Path
        Written figure files.
    numbers : list of Number
        The figure's headline numbers (empty unless rendered).
    seconds : float
        Wall time.
    """

    name: str
    status: str
    message: str = ""
    files: list[Path] = field(default_factory=list)
    numbers: list[Number] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """``True`` when the figure rendered."""
        return self.status == "rendered"


def render(spec: FigureSpec, out_dir: Path, cache_dir: Path = CACHE_DIR, refresh: bool = False,
           formats: Sequence[str] = style.FORMATS) -> Outcome:
    """Prepare, draw, save and collect the numbers of one figure; never raises for the figure.

    Parameters
    ----------
    spec : FigureSpec
        The figure.
    out_dir : Path
        Folder for ``<name>.<fmt>``.
    cache_dir : Path
        Folder for the figure's cached ``prepare()`` results.
    refresh : bool
        Recompute instead of reading the cache.
    formats : sequence of str
        File formats.

    Returns
    -------
    Outcome

    Notes
    -----
    No matplotlib backend is selected (that would change the caller's): ``draw()`` returns a
    :class:`matplotlib.figure.Figure` made without pyplot, and saving it picks the canvas for
    each file format, so this works headless as it is.

    Examples
    --------
    >>> import tempfile
    >>> render(FIGURES[0], Path(tempfile.mkdtemp()), Path(tempfile.mkdtemp())).status
    'rendered'
    """
    t0 = time.perf_counter()
    try:
        mod = spec.load()
        data = mod.prepare(cache_dir=cache_dir, refresh=refresh)
        fig = mod.draw(data)
        files = style.save(fig, out_dir, spec.name, formats)
        nums = list(mod.numbers(data))
    except MissingInput as err:
        return Outcome(spec.name, "missing input", str(err), seconds=time.perf_counter() - t0)
    except Exception as err:  # reported with its traceback and in the exit status
        log.exception("%s failed", spec.name)
        return Outcome(spec.name, "failed", f"{type(err).__name__}: {err}",
                       seconds=time.perf_counter() - t0)
    bad = [n.id for n in nums if n.figure != spec.name]
    if bad:
        return Outcome(spec.name, "failed", f"numbers {bad} do not name figure {spec.name}",
                       seconds=time.perf_counter() - t0)
    return Outcome(spec.name, "rendered", files=files, numbers=nums,
                   seconds=time.perf_counter() - t0)


def render_all(specs: Sequence[FigureSpec], out_dir: Path = OUT_DIR, cache_dir: Path = CACHE_DIR,
               refresh: bool = False, formats: Sequence[str] = style.FORMATS,
               progress: bool = True) -> list[Outcome]:
    """Render ``specs`` one after another with a progress bar, then write the numbers report.

    Parameters
    ----------
    specs : sequence of FigureSpec
        Figures to render, in order.
    out_dir, cache_dir : Path
        Output and cache folders.
    refresh : bool
        Recompute cached ``prepare()`` results.
    formats : sequence of str
        File formats.
    progress : bool
        Show the progress bar.

    Returns
    -------
    list of Outcome

    Examples
    --------
    >>> import tempfile
    >>> out, cache = Path(tempfile.mkdtemp()), Path(tempfile.mkdtemp())
    >>> [o.ok for o in render_all(FIGURES, out, cache, progress=False)]
    [True]
    >>> sorted(p.name for p in out.iterdir())
    ['fig1.pdf', 'fig1.png', 'numbers.json', 'numbers.md']
    """
    out_dir = Path(out_dir)
    outcomes = []
    with logging_redirect_tqdm():
        # disable=None: no bar when stderr is not a terminal (CI logs stay clean)
        bar = tqdm(specs, desc="figures", unit="fig", disable=None if progress else True,
                   leave=False)
        for spec in bar:
            bar.set_postfix_str(spec.name)
            o = render(spec, out_dir, cache_dir, refresh, formats)
            outcomes.append(o)
            if o.ok:
                log.info("%-6s rendered in %.1f s -> %s", o.name, o.seconds,
                         ", ".join(p.name for p in o.files))
            elif o.status == "missing input":
                log.warning("%-6s NOT rendered: %s", o.name, o.message)
            else:
                log.error("%-6s FAILED: %s", o.name, o.message)
    status = {o.name: o.status if o.ok else f"{o.status}: {o.message}" for o in outcomes}
    rows = build_report([n for o in outcomes for n in o.numbers], status=status)
    md, js = write_report(rows, out_dir, status)
    log.info("numbers report -> %s, %s", md, js)
    return outcomes


def _parser(registry: Sequence[FigureSpec]) -> argparse.ArgumentParser:
    names = ", ".join(s.name for s in registry)
    p = argparse.ArgumentParser(
        prog="python -m figures.make_all",
        description="Render the paper's figures (PNG + PDF) and the numbers report "
                    "(numbers.md, numbers.json: ours beside the paper's).",
    )
    p.add_argument("--only", nargs="+", metavar="FIG",
                   help=f"render only these figures (space or comma separated): {names}")
    p.add_argument("--out", type=Path, default=OUT_DIR,
                   help="output folder (default: out/figures at the repository root)")
    p.add_argument("--cache", type=Path, default=CACHE_DIR,
                   help="cache folder for prepare() results (default: .cache/figures)")
    p.add_argument("--refresh", action="store_true", help="recompute instead of using the cache")
    p.add_argument("--fast", action="store_true", help="only the figures marked fast (as CI)")
    p.add_argument("--format", nargs="+", default=list(style.FORMATS), dest="formats",
                   metavar="FMT", help="file formats (default: png pdf)")
    p.add_argument("--list", action="store_true", help="list the registered figures and exit")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, warnings only")
    return p


def main(argv: Sequence[str] | None = None, registry: Sequence[FigureSpec] = FIGURES) -> int:
    """Command line entry point; returns the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default: ``sys.argv[1:]``).
    registry : sequence of FigureSpec
        Figures to choose from (default: :data:`figures.registry.FIGURES`).

    Returns
    -------
    int
        0 when every selected figure rendered, 1 when one did not, 2 for bad arguments.

    Examples
    --------
    >>> main(["--list"])
    fig1   fast  Adapter banks as thalamocortical loops
    0
    """
    parser = _parser(registry)
    args = parser.parse_args(argv)
    level = logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(message)s")  # no-op if configured
    logging.getLogger("figures").setLevel(level)
    if args.list:
        sys.stdout.write("".join(f"{s.name:<6} {'fast' if s.fast else 'slow':<5} {s.title}\n"
                                 for s in registry))
        return 0
    names = None if args.only is None else [n for a in args.only for n in a.split(",") if n]
    try:
        specs = select(names, registry, fast_only=args.fast)
    except KeyError as err:
        parser.print_usage()
        log.error("%s", err.args[0])
        return 2
    outcomes = render_all(specs, args.out, args.cache, args.refresh, args.formats,
                          progress=not args.quiet)
    failed = [o for o in outcomes if not o.ok]
    log.info("%d of %d figures rendered into %s", len(outcomes) - len(failed), len(outcomes),
             args.out)
    for o in failed:
        log.warning("not rendered: %s (%s): %s", o.name, o.status, o.message)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
