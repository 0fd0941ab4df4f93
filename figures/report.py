"""The reproduction report: pages written from the numbers report, never typed by hand.

``python -m figures.make_all`` writes ``numbers.json`` (every number of every figure, ours beside
the paper's, with the training-seed spread). This module turns it into

- ``docs/results/<figure>.md``, one page per figure: its thumbnail, its caption (the panels and the
  choices where the paper is silent, from the figure module's docstring), its numbers beside the
  paper's with the seed spread, and the sections of the findings that discuss it, filled in;
- ``docs/results/index.md``: the figures, each with its thumbnail and how many of its numbers the
  paper gives;
- the "results at a glance" block of ``README.md`` (between ``<!-- glance:start -->`` and
  ``<!-- glance:end -->``): :data:`GLANCE`, about eight headline numbers, each linked to its
  figure's page;
- ``docs/findings.md`` from the hand-written ``docs/findings.in.md``, whose numbers are
  placeholders (``{{id}}`` ours, ``{{id|paper}}`` the paper's, ``{{id|seeds}}`` the seed spread)
  filled from the report, so the prose explains and the numbers cannot drift. A section whose
  heading ends in the figures it discusses, ``## Geometry and dynamics (Figure 5)`` or
  ``(Figures 6, S1)``, is also shown on those figures' pages;

and keeps the ``numbers.json`` they were written from as ``docs/numbers.json``, so a test can
regenerate every page from it and compare (``tests/test_report.py``)::

    python -m figures.make_all                   # -> out/figures/numbers.json
    python -m figures.report out/figures/numbers.json

Example
-------
>>> rows = [{"figure": "fig6", "id": "transfer_twopetal_student", "what": "w", "ours": 0.0074,
...          "paper": 0.005, "approx": False, "unit": "m", "section": "§4", "status": "ok", "note": "",
...          "seeds_n": 1}]
>>> print(glance_table(rows).splitlines()[2])
| two-petal transfer, student (m) | 0.005 | 0.0074 | — | [Figure 6](docs/results/fig6.md) |
>>> figures_discussed("Compositional transfer (Figures 6, S1, S2)")
['fig6', 'figS1', 'figS2']
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path
from typing import Any

from cabra_analysis.files import atomic_write_text
from figures.caption import caption_markdown
from figures.numbers import DASH, format_spread, format_value
from figures.paths import OUT_DIR, REPO_ROOT
from figures.registry import FIGURES, FigureSpec

__all__ = ["GLANCE", "figure_page", "figure_pages", "figure_table", "figures_discussed", "findings_sections", "glance_table",
           "render_template", "results_index", "update_readme", "write_pages"]

REPO = REPO_ROOT
DOCS = REPO / "docs"
#: (number id in the report, how the README names it): the results at a glance
GLANCE = (
    ("student_compound_hand_l1", "student tracking of the teacher, hand L1 (m)"),
    ("effective_rank_core", "effective rank, core manifold"),
    ("effective_rank_per_adapter", "effective rank, per adapter"),
    ("overlap_student_offdiag_mean", "student subspace overlap between tasks"),
    ("dsa_student_offdiag_mean", "student DSA distance between tasks"),
    ("transfer_twopetal_teacher", "two-petal transfer, teacher (m)"),
    ("transfer_twopetal_student", "two-petal transfer, student (m)"),
    ("transfer_butterfly_student", "butterfly transfer, student (m)"),
    ("student_retraction_codes_distinct", "distinct retraction codes"),
)
START, END = "<!-- glance:start -->", "<!-- glance:end -->"


def _figure_title(name: str) -> str:
    m = re.fullmatch(r"fig(S?)(\d+)", name)
    return f"Figure {m.group(1)}{m.group(2)}" if m else name.replace("_", " ").capitalize()


def _spec(name: str) -> FigureSpec | None:
    return next((spec for spec in FIGURES if spec.name == name), None)


#: the report's name for the paper's numbers that no figure draws, and the page that lists them
UNDRAWN, UNDRAWN_PAGE = "none", "other"


def _page_name(fig: str) -> str:
    return UNDRAWN_PAGE if fig == UNDRAWN else fig


def _thumbnail(fig: str, alt: str) -> str:
    """The figure's thumbnail as Markdown, or "" where none was rendered (``make_all --thumbnails
    docs/figures`` writes them; a figure whose input is not shipped yet has none)."""
    shown = fig != UNDRAWN and (DOCS / "figures" / f"{fig}_thumb.png").is_file()
    return f"![{alt}](../figures/{fig}_thumb.png)" if shown else ""


def _title(fig: str) -> str:
    if fig == UNDRAWN:
        return "The paper's numbers that no figure draws"
    spec = _spec(fig)
    return f"{_figure_title(fig)}: {spec.title}" if spec else _figure_title(fig)


def _by_figure(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """The rows grouped by figure: every registered figure in the registry's order (one that
    reports no number of its own with none), then the others."""
    groups: dict[str, list[dict[str, Any]]] = {spec.name: [] for spec in FIGURES}
    for r in rows:
        groups.setdefault(r["figure"], []).append(r)
    return groups


def glance_table(rows: list[dict[str, Any]], link: str = "docs/results") -> str:
    """The results at a glance: the paper's value, ours (the shipped models), the training-seed
    spread, and the figure's page under ``link``."""
    by_id = {r["id"]: r for r in rows}
    lines = ["| | paper | ours | training seeds | where |", "|---|---|---|---|---|"]
    for key, label in GLANCE:
        r = by_id.get(key)
        if r is None:
            continue
        lines.append(f"| {label} | {format_value(r['paper'], r.get('approx', False))} | {format_value(r['ours'])} "
                     f"| {format_spread(r)} | [{_figure_title(r['figure'])}]({link}/{_page_name(r['figure'])}.md) |")
    return "\n".join(lines)


_INTRO = ("Generated by `python -m figures.report` from the numbers report of `python -m figures.make_all` "
          f"(`docs/numbers.json`); do not edit by hand. `~` marks values the paper gives as approximate, "
          f"{DASH} a value that is not there. \"ours (shipped)\" is the shipped model; the seed column is the "
          "spread over the headline recipe's training seeds that ship.")


def results_index(rows: list[dict[str, Any]]) -> str:
    """``docs/results/index.md``: one line per figure with its page, thumbnail and count of numbers."""
    groups = _by_figure(rows)
    out = ["# Results: our numbers beside the paper's", "", _INTRO, "",
           "Each figure has a page: the figure, what its panels show and the choices the paper leaves "
           "open, every number it reports beside the paper's, and what the differences mean "
           "(from [the findings](../findings.md)).", "",
           "| figure | | numbers | with a paper value |", "|---|---|---|---|"]
    for fig, group in groups.items():
        with_paper = sum(r["paper"] is not None for r in group)
        thumb = _thumbnail(fig, fig)
        out.append(f"| [{_title(fig)}]({_page_name(fig)}.md) | {thumb} | {len(group)} | {with_paper} |")
    out += ["", "```{toctree}", ":hidden:", ""] + [_page_name(fig) for fig in groups] + ["```", ""]
    return "\n".join(out)


def figures_discussed(heading: str) -> list[str]:
    """The figures a findings heading names at its end: ``"... (Figures 6, S1)"`` -> fig6, figS1."""
    m = re.search(r"\(Figures? ([^)]*)\)\s*$", heading)
    return [f"fig{part.strip()}" for part in m.group(1).split(",")] if m else []


def findings_sections(template: str) -> list[tuple[str, str]]:
    """The ``## `` sections of the findings template, as (heading, body)."""
    parts = re.split(r"^## (.+)$", template, flags=re.M)
    return [(parts[i].strip(), parts[i + 1].strip()) for i in range(1, len(parts), 2)]


def figure_table(rows: list[dict[str, Any]]) -> str:
    """One figure's numbers as a table narrow enough for a page: what (with the number's id), ours,
    the training-seed spread, the paper's value (with where the paper gives it) and the unit.

    >>> print(figure_table([{"id": "a", "what": "w", "note": "", "ours": 1.0, "paper": 2.0, "approx": True,
    ...                      "unit": "m", "section": "§4", "status": "ok", "seeds_n": 1}]).splitlines()[2])
    | w (`a`) | 1 | — | ~2 (§4) | m |
    """
    lines = ["| number | ours | training seeds: mean ± sd (n) | paper | unit |", "|---|---|---|---|---|"]
    for r in rows:
        what = r["what"] + (f" ({r['note']})" if r["note"] else "") + f" (`{r['id']}`)"
        where = [x for x in (r["section"] if r["section"] != DASH else "",
                             r["status"] if r["status"] not in ("ok", "ours only") else "") if x]
        paper = format_value(r["paper"], r.get("approx", False)) + (f" ({'; '.join(where)})" if where else "")
        cells = [what, format_value(r["ours"]), format_spread(r), paper, r["unit"]]
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def figure_page(fig: str, rows: list[dict[str, Any]], caption: str = "",
                findings: list[tuple[str, str]] = ()) -> str:
    """``docs/results/<fig>.md``: the figure, its caption, its numbers and the findings about it.

    Parameters
    ----------
    fig : str
        The figure's name (``fig6``).
    rows : list of dict
        Its rows of the numbers report.
    caption : str
        The figure module's docstring.
    findings : list of (str, str)
        The findings sections (heading, filled body) that discuss this figure.
    """
    title = _title(fig)
    out = [f"# {title}", ""]
    if _thumbnail(fig, title):
        out += [_thumbnail(fig, title), ""]
    if caption:
        out += ["## The figure", "", caption_markdown(caption).replace("\n#### ", "\n### "), ""]
    out += ["## Our numbers beside the paper's", "", _INTRO, ""]
    out += [figure_table(rows) if rows else
            "This figure reports no number of its own: what it draws is in the seed columns of the other "
            "figures' pages.", ""]
    if findings:
        out += ["## What the numbers mean", ""]
        for heading, body in findings:
            out += [f"### {heading}", "", body, ""]
        out += ["All the findings, figure by figure: [findings](../findings.md).", ""]
    return "\n".join(out)


def _caption(fig: str) -> str:
    spec = _spec(fig)
    return (spec.load().__doc__ or "") if spec else ""


def figure_pages(rows: list[dict[str, Any]], findings_template: str = "") -> dict[str, str]:
    """Every figure's page (``{name: markdown}``), with the findings that name it filled from ``rows``."""
    sections = findings_sections(render_template(findings_template, rows)) if findings_template else []
    return {fig: figure_page(fig, group, _caption(fig),
                             [(h, b) for h, b in sections if fig in figures_discussed(h)])
            for fig, group in _by_figure(rows).items()}


def render_template(text: str, rows: list[dict[str, Any]]) -> str:
    """``text`` with each ``{{id}}``, ``{{id|paper}}`` and ``{{id|seeds}}`` replaced from ``rows``.

    >>> render_template("ours {{a}}, paper {{a|paper}}", [{"id": "a", "ours": 0.01234, "paper": 0.01,
    ...                                                     "approx": True, "seeds_n": 1}])
    'ours 0.01234, paper ~0.01'
    """
    by_id = {r["id"]: r for r in rows}

    def fill(m: re.Match) -> str:
        key, _, what = m.group(1).partition("|")
        if key not in by_id:
            raise KeyError(f"the template names {key!r}, which the numbers report does not hold")
        r = by_id[key]
        if what == "paper":
            return format_value(r["paper"], r.get("approx", False))
        if what == "seeds":
            return format_spread(r)
        if what:
            raise ValueError(f"unknown placeholder form {m.group(0)!r}: use {{{{id}}}}, {{{{id|paper}}}} or {{{{id|seeds}}}}")
        if r["ours"] is None:
            raise ValueError(f"{key!r} has no value of ours in this report ({r['status']})")
        return format_value(r["ours"])

    return re.sub(r"\{\{([^}]+)\}\}", fill, text)


def update_readme(text: str, rows: list[dict[str, Any]]) -> str:
    """``text`` (the README) with its glance block rewritten from ``rows``."""
    if START not in text or END not in text:
        raise ValueError(f"the README has no {START} ... {END} block to fill")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{START}\n{glance_table(rows)}\n{END}{tail}"


def write_pages(numbers_json: Path, docs: Path = DOCS, readme: Path = REPO / "README.md") -> list[Path]:
    """Write the reproduction pages, ``docs/findings.md``, the README's glance block and
    ``docs/numbers.json`` from ``numbers_json``; return the files written."""
    rows = json.loads(Path(numbers_json).read_text())
    results = docs / "results"
    results.mkdir(parents=True, exist_ok=True)
    if Path(numbers_json).resolve() != (docs / "numbers.json").resolve():
        shutil.copyfile(numbers_json, docs / "numbers.json")
    template = (docs / "findings.in.md").read_text() if (docs / "findings.in.md").exists() else ""
    written = [docs / "numbers.json", results / "index.md"]
    atomic_write_text(results / "index.md", results_index(rows))
    for fig, page in figure_pages(rows, template).items():
        atomic_write_text(results / f"{_page_name(fig)}.md", page)
        written.append(results / f"{_page_name(fig)}.md")
    for stale in set(results.glob("*.md")) - set(written):  # a figure that left the report
        stale.unlink()
    if template:
        atomic_write_text(docs / "findings.md", render_template(template, rows))
        written.append(docs / "findings.md")
    atomic_write_text(readme, update_readme(readme.read_text(), rows))
    return written + [readme]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m figures.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("numbers", type=Path, nargs="?", default=OUT_DIR / "numbers.json",
                        help="the numbers report of make_all (default: out/figures/numbers.json)")
    args = parser.parse_args(argv)
    if not args.numbers.is_file():
        parser.error(f"no numbers report at {args.numbers}: run python -m figures.make_all first")
    for path in write_pages(args.numbers):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
