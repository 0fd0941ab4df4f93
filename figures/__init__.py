"""The paper's figures: ``python -m figures.make_all`` renders them all, with a numbers report.

Layout
------
``figN_name.py``
    One module per paper figure: ``prepare(cache_dir, refresh)`` computes and caches,
    ``draw(data)`` only plots (one ``panel_*(ax, data)`` per panel), ``numbers(data)`` returns
    the figure's headline numbers.
``registry.py``
    ``FIGURES``, the ordered list that ``make_all`` walks.
``style.py``
    The one style (``with figure_style(): ...``), sizes, colours, ``panel_label``, ``save``.
``numbers.py``, ``paper_numbers.toml``
    Ours beside the paper's values (the package's own copy, with the section of each).
``paths.py``
    Repository-rooted paths (``DATA_DIR``, ``OUT_DIR``, ``CACHE_DIR``) and ``MissingInput`` /
    ``require(path, command)`` for inputs that have not been made yet.

Adding a figure
---------------
1. Write ``figures/figN_name.py`` with ``prepare``, ``draw`` and ``numbers`` (see
   ``fig1_thalamocortical.py``); in ``prepare`` call ``require(DATA_DIR / ..., "<command>")``
   for every shipped or cached input, so a missing one is reported with the command that
   makes it; give each ``Number`` the ``paper_id`` of ``paper_numbers.toml`` it reproduces.
2. Add ``FigureSpec("figN", "figures.figN_name", "<paper title>", fast=<renders in seconds>)``
   to ``FIGURES`` in ``registry.py``.
3. Add its tests to ``tests/test_figures.py`` (content, then that it draws).

Nothing heavy is imported here, so reading the registry stays cheap; a missing extra is named at once.
"""
from importlib.util import find_spec

_missing = [name for name in ("torch", "matplotlib", "seaborn") if find_spec(name) is None]
if _missing:  # the analysis library installs without these; the figures need them
    raise ImportError(f"the figures need {', '.join(_missing)}, not installed: pip install \"cabra[figures]\"")
