"""Render every registered figure and the numbers report: ``python -m figures.make_all``.

For each figure of :data:`figures.registry.FIGURES` (or those named by ``--only``) it runs
``prepare()`` (cached), ``draw()`` and ``numbers()``, writes ``<name>.png`` and ``<name>.pdf``
into ``--out`` (default ``out/figures`` at the repository root), and at the end writes
``numbers.md`` and ``numbers.json`` (ours beside the paper's) and ``index.html``, a gallery: each
figure with its caption (the panels and the choices, from its module's docstring) and its numbers
beside the paper's. A figure whose input is missing is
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
import html
import logging
import multiprocessing
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from tqdm.auto import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from cabra_analysis.files import atomic_output, atomic_write_text
from figures import style
from figures.caption import caption_html
from figures.numbers import Number, build_report, format_spread, format_value, write_report
from figures.paths import CACHE_DIR, OUT_DIR, MissingInput
from figures.registry import FIGURES, FigureSpec, one_thread_process, select, usable_cores

__all__ = ["Outcome", "caption_html", "default_jobs", "main", "render", "render_all", "timing_table",
           "write_gallery", "write_thumbnails"]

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
    title : str
        The figure's title (from the registry).
    caption : str
        The figure module's docstring (what each panel shows, the choices it made), for the gallery.
    """

    name: str
    status: str
    message: str = ""
    files: list[Path] = field(default_factory=list)
    numbers: list[Number] = field(default_factory=list)
    seconds: float = 0.0
    title: str = ""
    caption: str = ""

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
    info = dict(title=spec.title)
    try:
        mod = spec.load()
        info["caption"] = mod.__doc__ or ""
        data = mod.prepare(cache_dir=cache_dir, refresh=refresh)
        fig = mod.draw(data)
        files = style.save(fig, out_dir, spec.name, formats)
        nums = list(mod.numbers(data))
    except MissingInput as err:
        return Outcome(spec.name, "missing input", str(err), seconds=time.perf_counter() - t0, **info)
    except Exception as err:  # reported with its traceback and in the exit status
        log.exception("%s failed", spec.name)
        return Outcome(spec.name, "failed", f"{type(err).__name__}: {err}",
                       seconds=time.perf_counter() - t0, **info)
    bad = [n.id for n in nums if n.figure != spec.name]
    if bad:
        return Outcome(spec.name, "failed", f"numbers {bad} do not name figure {spec.name}",
                       seconds=time.perf_counter() - t0, **info)
    return Outcome(spec.name, "rendered", files=files, numbers=nums,
                   seconds=time.perf_counter() - t0, **info)


_CSS = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
img{max-width:100%;border:1px solid #ddd}table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0 2em}
td,th{border:1px solid #ccc;padding:0.2em 0.5em;text-align:left;vertical-align:top}th{background:#f3f3f3}
.lead{font-weight:bold}.status{color:#a00}section{margin-bottom:3em}code{font-size:0.9em}"""


def write_gallery(outcomes: Sequence[Outcome], rows: Sequence[dict], out_dir: Path) -> Path:
    """Write ``index.html`` into ``out_dir``: each figure (its PNG, linked to its PDF), its caption and
    its rows of the numbers report (ours beside the paper's); figures not rendered say why.

    Examples
    --------
    >>> import tempfile
    >>> o = Outcome("fig9", "missing input", "missing input data/x", title="Demo", caption="Demo.")
    >>> path = write_gallery([o], [], Path(tempfile.mkdtemp()))
    >>> "missing input data/x" in path.read_text()
    True
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>cabra figures</title>",
             f"<style>{_CSS}</style></head><body><h1>cabra: the paper's figures, reproduced</h1>",
             "<p>Written by <code>python -m figures.make_all</code>. Each figure with its caption and its "
             "numbers beside the paper's (<code>~</code>: the paper's value is approximate; — : none given). "
             "All rows: <a href='numbers.md'>numbers.md</a>, <a href='numbers.json'>numbers.json</a>.</p>"]
    for o in outcomes:
        parts.append(f"<section id='{html.escape(o.name)}'><h2>{html.escape(o.name)}: {html.escape(o.title)}</h2>")
        png = [f for f in o.files if f.suffix == ".png"]
        pdf = [f for f in o.files if f.suffix == ".pdf"]
        if o.ok and png:
            img = f"<img src='{html.escape(png[0].name)}' alt='{html.escape(o.name)}'>"
            parts.append(f"<a href='{html.escape(pdf[0].name)}'>{img}</a>" if pdf else img)
        elif not o.ok:
            parts.append(f"<p class='status'>Not rendered ({html.escape(o.status)}): {html.escape(o.message)}</p>")
        parts.append(caption_html(o.caption))
        mine = [r for r in rows if r["figure"] == o.name]
        if mine:
            parts.append("<table><tr><th>number</th><th>what</th><th>ours</th><th>training seeds</th><th>paper</th>"
                         "<th>unit</th><th>paper section</th><th>status</th></tr>")
            for r in mine:
                what = html.escape(r["what"]) + (f"<br><small>{html.escape(r['note'])}</small>" if r["note"] else "")
                parts.append(f"<tr><td><code>{html.escape(r['id'])}</code></td><td>{what}</td>"
                             f"<td>{format_value(r['ours'])}</td><td>{html.escape(format_spread(r))}</td>"
                             f"<td>{format_value(r['paper'], r['approx'])}</td>"
                             f"<td>{html.escape(r['unit'])}</td><td>{html.escape(r['section'])}</td>"
                             f"<td>{html.escape(r['status'])}</td></tr>")
            parts.append("</table>")
        parts.append(f"<p><small>{o.seconds:.1f} s this run</small></p></section>")
    parts.append("</body></html>\n")
    path = out_dir / "index.html"
    atomic_write_text(path, "\n".join(parts))
    return path


def default_jobs() -> int:
    """``make_all``'s default number of figure processes: the cores this process may use."""
    return usable_cores()


def _render_in_processes(specs: Sequence[FigureSpec], jobs: int, bar, render_args: tuple) -> list[Outcome]:
    """Render ``specs`` in ``jobs`` processes of one thread each: the most expensive ready figure
    first, a figure ready once the figures it comes ``after`` are done."""
    selected = {spec.name for spec in specs}
    todo = sorted(specs, key=lambda spec: -spec.cost)
    done: dict[str, Outcome] = {}
    context = multiprocessing.get_context("spawn")  # no torch state forked into the workers
    with ProcessPoolExecutor(jobs, mp_context=context, initializer=one_thread_process,
                             initargs=(logging.getLogger("figures").getEffectiveLevel(),)) as pool:
        running: dict[Any, FigureSpec] = {}
        while todo or running:
            ready = [spec for spec in todo if all(n in done or n not in selected for n in spec.after)]
            for spec in ready[:max(0, jobs - len(running))]:
                todo.remove(spec)
                running[pool.submit(render, spec, *render_args)] = spec
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                spec = running.pop(future)
                try:
                    outcome = future.result()
                except Exception as err:  # the process itself died (killed, out of memory)
                    outcome = Outcome(spec.name, "failed", f"its process died: {type(err).__name__}: {err}",
                                      title=spec.title)
                done[spec.name] = outcome
                _log_outcome(outcome)
                bar.update()
    return [done[spec.name] for spec in specs]


def _log_outcome(o: Outcome) -> None:
    if o.ok:
        log.info("%-6s rendered in %.1f s -> %s", o.name, o.seconds, ", ".join(p.name for p in o.files))
    elif o.status == "missing input":
        log.warning("%-6s NOT rendered: %s", o.name, o.message)
    else:
        log.error("%-6s FAILED: %s", o.name, o.message)


def timing_table(outcomes: Sequence[Outcome], wall: float) -> str:
    """The seconds each figure took, and the run's wall time (less than their sum with ``--jobs``).

    >>> print(timing_table([Outcome("fig1", "rendered", seconds=5.5)], 6.0))
    figure   seconds  status
    fig1         5.5  rendered
    all          6.0  wall time (sum of the figures 5.5)
    """
    lines = [f"{'figure':<8} {'seconds':>7}  status"]
    lines += [f"{o.name:<8} {o.seconds:7.1f}  {o.status}" for o in outcomes]
    lines.append(f"{'all':<8} {wall:7.1f}  wall time (sum of the figures {sum(o.seconds for o in outcomes):.1f})")
    return "\n".join(lines)


def render_all(specs: Sequence[FigureSpec], out_dir: Path = OUT_DIR, cache_dir: Path = CACHE_DIR,
               refresh: bool = False, formats: Sequence[str] = style.FORMATS,
               progress: bool = True, jobs: int = 1) -> list[Outcome]:
    """Render ``specs`` with a progress bar, then write the numbers report and the gallery.

    Parameters
    ----------
    specs : sequence of FigureSpec
        Figures to render; the report lists them in this order.
    out_dir, cache_dir : Path
        Output and cache folders.
    refresh : bool
        Recompute cached ``prepare()`` results.
    formats : sequence of str
        File formats.
    progress : bool
        Show the progress bar.
    jobs : int
        ``1`` renders in this process, one figure after another; more renders in that many
        processes of one thread each, the most expensive figures (by the registry's ``cost``)
        first, each figure after those it names in ``after``.

    Returns
    -------
    list of Outcome

    Examples
    --------
    >>> import tempfile
    >>> out, cache = Path(tempfile.mkdtemp()), Path(tempfile.mkdtemp())
    >>> [o.ok for o in render_all(FIGURES[:1], out, cache, progress=False)]
    [True]
    >>> sorted(p.name for p in out.iterdir())
    ['fig1.pdf', 'fig1.png', 'index.html', 'numbers.json', 'numbers.md']
    """
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    with logging_redirect_tqdm():
        # disable=None: no bar when stderr is not a terminal (CI logs stay clean)
        bar = tqdm(total=len(specs), desc="figures", unit="fig", disable=None if progress else True,
                   leave=False)
        if jobs > 1 and len(specs) > 1:
            outcomes = _render_in_processes(specs, jobs, bar, (out_dir, cache_dir, refresh, formats))
        else:
            outcomes = []
            for spec in specs:
                bar.set_postfix_str(spec.name)
                outcomes.append(render(spec, out_dir, cache_dir, refresh, formats))
                _log_outcome(outcomes[-1])
                bar.update()
        bar.close()
    status = {o.name: o.status if o.ok else f"{o.status}: {o.message}" for o in outcomes}
    rows = build_report([n for o in outcomes for n in o.numbers], status=status)
    md, js = write_report(rows, out_dir, status)
    gallery = write_gallery(outcomes, rows, out_dir)
    log.info("numbers report -> %s, %s; gallery -> %s", md, js, gallery)
    processes = min(jobs, len(specs))
    log.info("timings (%d process%s):\n%s", processes, "es" if processes > 1 else "",
             timing_table(outcomes, time.perf_counter() - t0))
    return outcomes


def write_thumbnails(outcomes: Sequence[Outcome], dest: Path, width: int = 640) -> list[Path]:
    """Small PNG copies (``<name>_thumb.png``, ``width`` pixels, 64 colours) of the rendered figures,
    for the README.

    Examples
    --------
    >>> import tempfile
    >>> from matplotlib.figure import Figure
    >>> fig = Figure(figsize=(2, 1)); _ = fig.add_subplot().plot([0, 1])
    >>> png = style.save(fig, Path(tempfile.mkdtemp()), "demo", ["png"])
    >>> [p.name for p in write_thumbnails([Outcome("demo", "rendered", files=png)], Path(tempfile.mkdtemp()), 100)]
    ['demo_thumb.png']
    """
    from PIL import Image

    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    written = []
    for o in outcomes:
        for f in (f for f in o.files if f.suffix == ".png"):
            with Image.open(f) as im:
                im = im.convert("RGB")
                im = im.resize((width, max(1, round(im.height * width / im.width))), Image.LANCZOS)
                path = dest / f"{o.name}_thumb.png"
                with atomic_output(path) as tmp:
                    im.quantize(colors=64, method=Image.Quantize.MEDIANCUT).save(tmp, format="PNG", optimize=True)
                written.append(path)
    return written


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
    p.add_argument("--thumbnails", type=Path, metavar="DIR",
                   help="also write small PNG thumbnails of the rendered figures into DIR (e.g. docs/figures)")
    p.add_argument("--jobs", "-j", type=int, default=default_jobs(), metavar="N",
                   help="figures rendered at once, each in a process of one thread (default: the cores "
                        f"this process may use, {default_jobs()} here; 1: one after another in this process)")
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
    >>> main(["--list"])  # doctest: +ELLIPSIS
    fig1   fast  Adapter banks as thalamocortical loops
    fig2   fast  Teacher-student framework, from real data
    fig3   slow  Student execution of compound movements
    ...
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
    if args.jobs < 1:
        parser.error(f"--jobs: expected at least 1, got {args.jobs}")
    outcomes = render_all(specs, args.out, args.cache, args.refresh, args.formats,
                          progress=not args.quiet, jobs=args.jobs)
    if args.thumbnails is not None:
        log.info("thumbnails -> %s", ", ".join(str(p) for p in write_thumbnails(outcomes, args.thumbnails)))
    failed = [o for o in outcomes if not o.ok]
    log.info("%d of %d figures rendered into %s", len(outcomes) - len(failed), len(outcomes),
             args.out)
    for o in failed:
        log.warning("not rendered: %s (%s): %s", o.name, o.status, o.message)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
