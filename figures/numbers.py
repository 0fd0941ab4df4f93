"""The numbers report: our headline numbers beside the paper's.

Each figure module has a ``numbers(data)`` that returns a list of :class:`Number`. A number that
reproduces one the paper states names it by ``paper_id`` (a key of ``paper_numbers.toml``, the
package's own copy of the paper's values, each with the section that states it); a number the
paper does not give has ``paper_id=None`` and shows the paper's value as "—".

:func:`build_report` joins ours with the paper's: every paper number gets a row, filled with ours
when a rendered figure supplied it and otherwise marked with why not (figure not rendered, input
missing, not registered yet). :func:`write_report` writes ``numbers.md`` (a markdown table) and
``numbers.json`` (the same rows, machine-readable).

Examples
--------
>>> n = Number("fig1_demo", "fig1", "a demo number", 1.5e-15, "|dlambda|")
>>> rows = build_report([n], paper=[], status={"fig1": "rendered"})
>>> rows[0]["paper"] is None, rows[0]["ours"]
(True, 1.5e-15)
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

from cabra_analysis.files import atomic_write_text
from figures.paths import PAPER_NUMBERS

__all__ = ["Number", "build_report", "format_spread", "format_value", "load_paper_numbers", "to_markdown",
           "write_report"]

DASH = "—"


@dataclass(frozen=True)
class Number:
    """One headline number of ours.

    Parameters
    ----------
    id : str
        Unique key, e.g. ``"fig1_placement_error_motif1"``.
    figure : str
        Registry name of the figure that computes it (``"fig1"``).
    what : str
        One line saying what it is.
    value : float
        Our value.
    unit : str
        Unit, or what the value counts.
    paper_id : str, optional
        Key of the paper's value in ``paper_numbers.toml``; ``None`` when the paper gives none.
    note : str
        How it was computed (conditions, seeds), shown in the report.
    spread_of : str, optional
        Makes this the spread over training seeds of our number with this id: ``values`` holds one
        value per seed and ``value`` their mean; the report prints mean, sd and n in that number's
        row rather than a row of its own.
    values : tuple of float
        The per-seed values (with ``spread_of``).

    Examples
    --------
    >>> Number("x", "fig1", "demo", 0.1, "Hz").paper_id is None
    True
    >>> s = Number.spread("x", "seeds", [0.1, 0.3])
    >>> s.spread_of, round(s.value, 3), s.sd, s.n
    ('x', 0.2, 0.1414213562373095, 2)
    """

    id: str
    figure: str
    what: str
    value: float
    unit: str
    paper_id: str | None = None
    note: str = ""
    spread_of: str | None = None
    values: tuple[float, ...] = ()

    @classmethod
    def spread(cls, of: str, figure: str, values, note: str = "") -> "Number":
        """The spread over training seeds of our number ``of``: one value per seed."""
        values = tuple(float(v) for v in values)
        if not values:
            raise ValueError(f"the seed spread of {of!r} needs at least one value")
        return cls(f"{of}@seeds", figure, f"{of} over training seeds", sum(values) / len(values), "",
                   note=note, spread_of=of, values=values)

    @property
    def n(self) -> int:
        """How many seeds (1 for a plain number)."""
        return len(self.values) or 1

    @property
    def sd(self) -> float:
        """Standard deviation over the seeds (ddof 1; NaN for fewer than two)."""
        if len(self.values) < 2:
            return math.nan
        m = sum(self.values) / len(self.values)
        return math.sqrt(sum((v - m) ** 2 for v in self.values) / (len(self.values) - 1))


def load_paper_numbers(path: Path = PAPER_NUMBERS) -> list[dict[str, Any]]:
    """The paper's headline numbers (``[[number]]`` tables of ``paper_numbers.toml``).

    Parameters
    ----------
    path : Path
        Defaults to the package's copy.

    Returns
    -------
    list of dict
        Each with ``id``, ``figure``, ``section``, ``what``, ``value``, ``unit`` and optionally
        ``approx`` and ``note``.

    Examples
    --------
    >>> paper = load_paper_numbers()
    >>> next(p for p in paper if p["id"] == "overlap_teacher_offdiag_mean")["value"]
    0.69
    """
    with open(path, "rb") as f:
        entries = tomllib.load(f)["number"]
    ids = [e["id"] for e in entries]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise ValueError(f"{path}: duplicate ids {sorted(dup)}")
    for e in entries:
        missing = {"id", "figure", "section", "what", "value", "unit"} - set(e)
        if missing:
            raise ValueError(f"{path}: number {e.get('id', '?')} lacks {sorted(missing)}")
    return entries


def format_value(x: float | None, approx: bool = False) -> str:
    """Compact text for a value: ``None`` as "—", 4 significant digits, ``~`` when approximate.

    Examples
    --------
    >>> format_value(0.6912), format_value(3.2e-15), format_value(None), format_value(30, True)
    ('0.6912', '3.2e-15', '—', '~30')
    """
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return DASH
    text = f"{x:.4g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2g}"
    return ("~" if approx else "") + text


def build_report(
    ours: Iterable[Number],
    paper: list[dict[str, Any]] | None = None,
    status: Mapping[str, str] | None = None,
) -> list[dict[str, Any]]:
    """Rows of the report: the paper's numbers with ours beside them, then ours alone.

    Parameters
    ----------
    ours : iterable of Number
        What the rendered figures declared.
    paper : list of dict, optional
        The paper's numbers; defaults to :func:`load_paper_numbers`.
    status : mapping, optional
        Figure name -> ``"rendered"`` or why it was not (e.g. ``"missing input ..."``); used to
        say why a paper number has no value of ours.

    Returns
    -------
    list of dict
        Keys ``figure``, ``id``, ``what``, ``ours``, ``paper``, ``approx``, ``unit``,
        ``section``, ``status``, ``note``.

    Raises
    ------
    ValueError
        If one of ours names a ``paper_id`` the paper file lacks, or two share an id.

    Examples
    --------
    >>> paper = [{"id": "p", "figure": "fig9", "section": "§1", "what": "w", "value": 2.0,
    ...           "unit": "m"}]
    >>> rows = build_report([], paper, status={})
    >>> rows[0]["ours"] is None, rows[0]["status"]
    (True, 'fig9 not registered yet')
    """
    paper = load_paper_numbers() if paper is None else paper
    status = dict(status or {})
    ours = list(ours)
    spreads = {n.spread_of: n for n in ours if n.spread_of is not None}
    ours = [n for n in ours if n.spread_of is None]
    by_id = {p["id"]: p for p in paper}
    seen: set[str] = set()
    matched: dict[str, Number] = {}
    for n in ours:
        if n.id in seen:
            raise ValueError(f"two numbers share the id {n.id!r}")
        seen.add(n.id)
        if n.paper_id is not None:
            if n.paper_id not in by_id:
                raise ValueError(f"number {n.id!r} names paper_id {n.paper_id!r}, which "
                                 f"paper_numbers.toml does not have")
            matched[n.paper_id] = n

    rows = []
    for p in paper:
        n = matched.get(p["id"])
        fig = p["figure"]
        if n is not None:
            why = "ok"
        elif fig == "none":
            why = "not a figure number"
        elif fig in status:
            why = "not computed" if status[fig] == "rendered" else f"{fig}: {status[fig]}"
        else:
            why = f"{fig} not registered yet"
        rows.append({
            "figure": fig, "id": p["id"], "what": p["what"],
            "ours": None if n is None else float(n.value), "paper": p["value"],
            "approx": bool(p.get("approx", False)), "unit": p["unit"],
            "section": p["section"], "status": why,
            "note": "; ".join(s for s in (p.get("note", ""), n.note if n else "") if s),
            **_seed_cells(spreads.pop(n.id, None) if n is not None else None),
        })
    for n in ours:
        if n.paper_id is None:
            rows.append({
                "figure": n.figure, "id": n.id, "what": n.what, "ours": float(n.value),
                "paper": None, "approx": False, "unit": n.unit, "section": DASH,
                "status": "ours only", "note": n.note, **_seed_cells(spreads.pop(n.id, None)),
            })
    for of, sp in spreads.items():  # the number itself was not rendered this run
        rows.append({"figure": sp.figure, "id": of, "what": sp.what, "ours": None, "paper": None,
                     "approx": False, "unit": "", "section": DASH, "status": "seed spread only",
                     "note": sp.note, **_seed_cells(sp)})
    return rows


def _seed_cells(spread: Number | None) -> dict[str, Any]:
    """A row's seed columns: the per-seed values, their mean, sd (ddof 1) and n."""
    if spread is None:
        return {"seeds": None, "seeds_mean": None, "seeds_sd": None, "seeds_n": 1}
    return {"seeds": list(spread.values), "seeds_mean": float(spread.value),
            "seeds_sd": None if spread.n < 2 else spread.sd, "seeds_n": spread.n}


def format_spread(row: Mapping[str, Any]) -> str:
    """A row's seed columns as ``mean ± sd (n=N)``; "—" for a number of one seed.

    Examples
    --------
    >>> format_spread({"seeds_mean": 0.2, "seeds_sd": 0.01414, "seeds_n": 3})
    '0.2 ± 0.014 (n=3)'
    >>> format_spread({"seeds_n": 1})
    '—'
    """
    if row.get("seeds_n", 1) < 2:
        return DASH
    return f"{format_value(row['seeds_mean'])} ± {row['seeds_sd']:.2g} (n={row['seeds_n']})"


def to_markdown(rows: list[dict[str, Any]]) -> str:
    """The rows as one markdown table.

    Examples
    --------
    >>> print(to_markdown([{"figure": "fig1", "id": "a", "what": "w", "ours": 1.0,
    ...     "paper": None, "approx": False, "unit": "Hz", "section": "—", "status": "ours only",
    ...     "note": ""}]).splitlines()[2])
    | fig1 | a | w | 1 | — | — | Hz | — | ours only |
    """
    head = ("| figure | number | what | ours (shipped) | training seeds: mean ± sd (n) | paper | unit "
            "| paper section | status |")
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        what = r["what"] + (f" ({r['note']})" if r["note"] else "")
        cells = [r["figure"], r["id"], what, format_value(r["ours"]), format_spread(r),
                 format_value(r["paper"], r["approx"]), r["unit"], r["section"], r["status"]]
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def write_report(rows: list[dict[str, Any]], out_dir: Path,
                 status: Mapping[str, str] | None = None) -> tuple[Path, Path]:
    """Write ``numbers.md`` and ``numbers.json`` into ``out_dir``.

    Parameters
    ----------
    rows : list of dict
        From :func:`build_report`.
    out_dir : Path
        Output folder.
    status : mapping, optional
        Figure name -> ``"rendered"`` or why not; listed above the table.

    Examples
    --------
    >>> import tempfile
    >>> md, js = write_report([], Path(tempfile.mkdtemp()))
    >>> md.name, js.name
    ('numbers.md', 'numbers.json')
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "numbers.md"
    js = out_dir / "numbers.json"
    figs = "".join(f"- {name}: {why}\n" for name, why in (status or {}).items())
    atomic_write_text(
        md,
        "# Headline numbers: ours beside the paper's\n\n"
        "Written by `python -m figures.make_all`. `~` marks values the paper gives as "
        "approximate; — means the paper states no value.\n\n"
        + (f"Figures this run:\n{figs}\n" if figs else "") + to_markdown(rows) + "\n",
    )
    atomic_write_text(js, json.dumps(rows, indent=1, ensure_ascii=False) + "\n")
    return md, js
