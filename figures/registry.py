"""Every figure that ``python -m figures.make_all`` renders, in order.

A figure is a module ``figures/figN_name.py`` with three functions:

``prepare(cache_dir=None, refresh=False) -> data``
    Computes (or loads from the cache) everything the figure shows. It raises
    :class:`figures.paths.MissingInput` (use :func:`figures.paths.require`) when a checkpoint or
    rollout it needs has not been made, naming the command that makes it.
``draw(data) -> matplotlib.figure.Figure``
    Only plots, one ``panel_x(ax, data)`` function per panel, inside
    :func:`figures.style.figure_style`; the figure is made as ``Figure(...)``, without pyplot, so
    no matplotlib backend is needed (none is selected).
``numbers(data) -> list[figures.numbers.Number]``
    Its headline numbers, each naming the paper's value by ``paper_id`` where there is one.

Adding a figure is one module plus one line in :data:`FIGURES` below::

    # figures/fig5_dsa_subspaces.py
    from figures.paths import DATA_DIR, require
    from figures.numbers import Number

    def prepare(cache_dir=None, refresh=False):
        path = require(DATA_DIR / "student" / "weights.safetensors",   # the shipped student
                       "python -m cabra_models train-student --out runs/student && "
                       "python -m cabra_models ship-student runs/student/best.pt --dest data/student")
        ...                         # compute, cache under cache_dir, return a dataclass
    def draw(data): ...             # Figure with panel functions
    def numbers(data):
        return [Number("fig5_overlap_student", "fig5", "student overlap, off-diag mean",
                       data.overlap_offdiag, "mean cos^2",
                       paper_id="overlap_student_offdiag_mean")]

    # and here:  FigureSpec("fig5", "figures.fig5_dsa_subspaces", "DSA and subspaces", fast=False)

Modules are imported only when their figure is rendered, so a figure whose imports fail does not
stop the others.

Examples
--------
>>> [spec.name for spec in FIGURES]
['fig1', 'fig2', 'fig3', 'fig4', 'fig5', 'fig6', 'figS1', 'figS2', 'figS3', 'figS4', 'seeds', 'over_training']
>>> select(["fig1"])[0].title
'Adapter banks as thalamocortical loops'

The input and the paper number that the sketch above names exist:

>>> from figures.numbers import load_paper_numbers
>>> from figures.paths import DATA_DIR, require
>>> weights = require(DATA_DIR / "student" / "weights.safetensors", "shipped with the repository")
>>> weights.relative_to(DATA_DIR).as_posix()
'student/weights.safetensors'
>>> "overlap_student_offdiag_mean" in {p["id"] for p in load_paper_numbers()}
True
"""

from __future__ import annotations

import importlib
import logging
import os
from dataclasses import dataclass
from types import ModuleType
from typing import Iterable, Sequence

__all__ = ["FIGURES", "FigureSpec", "one_thread_process", "select", "usable_cores"]


@dataclass(frozen=True)
class FigureSpec:
    """One registered figure.

    Parameters
    ----------
    name : str
        Short name, used by ``--only`` and as the output file stem (``fig1``).
    module : str
        Dotted module path holding ``prepare``, ``draw`` and ``numbers``.
    title : str
        The paper's figure title, for logs.
    fast : bool
        Renders in seconds from what ships (CI renders these with ``--fast``).
    after : tuple of str
        Figures that must have rendered first when they are rendered in the same run (their
        caches are this figure's inputs); ``make_all --jobs`` waits for them.
    cost : float
        Rough seconds a cold render takes on one core, for scheduling only: ``make_all --jobs``
        starts the most expensive figures first.

    Examples
    --------
    >>> spec = FigureSpec("fig1", "figures.fig1_thalamocortical", "demo")
    >>> callable(spec.load().prepare)
    True
    """

    name: str
    module: str
    title: str
    fast: bool = True
    after: tuple[str, ...] = ()
    cost: float = 5.0

    def load(self) -> ModuleType:
        """Import the figure's module and check it has ``prepare``, ``draw`` and ``numbers``."""
        mod = importlib.import_module(self.module)
        missing = [f for f in ("prepare", "draw", "numbers") if not callable(getattr(mod, f, None))]
        if missing:
            raise TypeError(f"figure {self.name}: module {self.module} lacks {missing}")
        return mod


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("fig1", "figures.fig1_thalamocortical", "Adapter banks as thalamocortical loops"),
    FigureSpec("fig2", "figures.fig2_framework", "Teacher-student framework, from real data"),
    FigureSpec("fig3", "figures.fig3_behavior", "Student execution of compound movements", fast=False,
               cost=160),
    FigureSpec("fig4", "figures.fig4_linear", "Emergent low-rank structure", fast=False, cost=60),
    FigureSpec("fig5", "figures.fig5_dsa_subspaces", "Teacher vs student dynamics and geometry", fast=False,
               cost=370),
    FigureSpec("fig6", "figures.fig6_transfer", "Out-of-distribution two-petal transfer"),
    FigureSpec("figS1", "figures.figS1_butterfly", "Butterfly transfer"),
    FigureSpec("figS2", "figures.figS2_auxloss", "Auxiliary-loss ablation: transfer"),
    FigureSpec("figS3", "figures.figS3_adapters", "Adapter-bank ablation: learning the suite"),
    FigureSpec("figS4", "figures.figS4_hard_transfer", "Hard (straight-through) two-petal transfer"),
    # after the figures whose numbers it repeats per seed: the shipped seed's come from their caches
    FigureSpec("seeds", "figures.seeds_spread", "Headline numbers over training seeds", fast=False,
               after=("fig3", "fig4", "fig5"), cost=15),
    FigureSpec("over_training", "figures.over_training", "Tracking against transfer over training"),
)


def usable_cores() -> int:
    """The cores this process may use (its CPU affinity where the system reports it): the default
    number of ``make_all``'s figure processes, and of Figure 5's DSA threads.

    >>> usable_cores() >= 1
    True
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def one_thread_process(level: int) -> None:
    """Initialise a worker process of figure work: one thread for BLAS and torch (two processes of
    two threads each on two cores run far slower than two of one), logging at ``level`` as the parent."""
    from threadpoolctl import threadpool_limits

    os.environ.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    threadpool_limits(limits=1)  # BLAS libraries already loaded; torch reads the variables above
    logging.basicConfig(level=level, format="%(levelname)s %(message)s")
    logging.getLogger("figures").setLevel(level)


def select(names: Iterable[str] | None = None, registry: Sequence[FigureSpec] = FIGURES,
           fast_only: bool = False) -> list[FigureSpec]:
    """The registered figures named in ``names`` (all when ``None``), in registry order.

    Parameters
    ----------
    names : iterable of str, optional
        Figure names; an unknown name raises ``KeyError`` listing the known ones.
    registry : sequence of FigureSpec
        Defaults to :data:`FIGURES`.
    fast_only : bool
        Keep only figures marked ``fast``.

    Returns
    -------
    list of FigureSpec

    Examples
    --------
    >>> select(["fig1"], fast_only=True)[0].name
    'fig1'
    """
    specs = list(registry)
    if names is not None:
        wanted = list(dict.fromkeys(names))
        known = {s.name for s in specs}
        unknown = [n for n in wanted if n not in known]
        if unknown:
            raise KeyError(f"unknown figure(s) {unknown}; registered: {sorted(known)}")
        specs = [s for s in specs if s.name in wanted]
    if fast_only:
        specs = [s for s in specs if s.fast]
    return specs
