"""The one style of every figure: sizes, colours, fonts, panel letters, saving.

Nothing is changed at import time. Draw inside :func:`figure_style` (a context manager over
``matplotlib.rc_context`` built from seaborn's ``paper`` context and ``ticks`` style), and save
with :func:`save`, which fixes the resolution explicitly so it does not depend on the global
rcParams.

Examples
--------
>>> from matplotlib.figure import Figure
>>> with figure_style():
...     fig = Figure(figsize=(DOUBLE_COLUMN, 2.0))
...     ax = fig.add_subplot()
...     panel_label(ax, "A")
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import matplotlib as mpl
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from cabra_analysis.files import atomic_output

__all__ = [
    "BASE_COLOR",
    "DOUBLE_COLUMN",
    "DPI",
    "FORMATS",
    "SINGLE_COLUMN",
    "figure_style",
    "motif_colors",
    "panel_label",
    "save",
]

SINGLE_COLUMN = 3.5  # inches
DOUBLE_COLUMN = 7.2  # inches
DPI = 300
FORMATS = ("png", "pdf")
BASE_COLOR = "0.6"  # gray for "the bare network" / reference elements

_RC = {
    "font.size": 7,
    "axes.titlesize": 7,
    "axes.labelsize": 7,
    "xtick.labelsize": 6,
    "ytick.labelsize": 6,
    "legend.fontsize": 6,
    "legend.frameon": False,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.linewidth": 0.6,
    "lines.linewidth": 1.0,
    "lines.markersize": 3,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "xtick.major.size": 2.5,
    "ytick.major.size": 2.5,
    "pdf.fonttype": 42,  # editable text in the PDF
    "svg.fonttype": "none",
    "figure.dpi": 100,
}


@contextmanager
def figure_style() -> Iterator[None]:
    """Apply the project's matplotlib/seaborn style for the duration of a ``with`` block.

    Examples
    --------
    >>> import matplotlib as mpl
    >>> before = mpl.rcParams["font.size"]
    >>> with figure_style():
    ...     mpl.rcParams["font.size"]
    7.0
    >>> mpl.rcParams["font.size"] == before
    True
    """
    import seaborn as sns  # imported when drawing, not when the registry is read

    rc = {**sns.axes_style("ticks"), **sns.plotting_context("paper"), **_RC}
    with mpl.rc_context(rc):
        yield


def motif_colors(k: int) -> list[tuple[float, float, float]]:
    """``k`` distinguishable colours (seaborn ``colorblind``), one per motif/task/code.

    Examples
    --------
    >>> len(motif_colors(4))
    4
    """
    import seaborn as sns

    return list(sns.color_palette("colorblind", k))


def panel_label(ax: Axes, letter: str, x: float = -0.18, y: float = 1.06) -> None:
    """Bold panel letter at the top left of ``ax`` (axes coordinates).

    Examples
    --------
    >>> fig = Figure(); ax = fig.add_subplot(); panel_label(ax, "B")
    >>> ax.texts[-1].get_text()
    'B'
    """
    ax.text(x, y, letter, transform=ax.transAxes, fontsize=9, fontweight="bold",
            va="bottom", ha="left")


def save(fig: Figure, out_dir: Path, stem: str, formats: Sequence[str] = FORMATS) -> list[Path]:
    """Write ``fig`` as ``out_dir/stem.<fmt>`` for each format; return the paths.

    Examples
    --------
    >>> import tempfile
    >>> fig = Figure(figsize=(1, 1)); _ = fig.add_subplot()
    >>> [p.suffix for p in save(fig, Path(tempfile.mkdtemp()), "demo")]
    ['.png', '.pdf']
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        path = out_dir / f"{stem}.{fmt}"
        with atomic_output(path) as tmp:  # a reader never sees half a figure
            fig.savefig(tmp, format=fmt, dpi=DPI, bbox_inches="tight", pad_inches=0.02)
        paths.append(path)
    return paths
