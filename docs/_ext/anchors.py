"""Heading anchors of the Markdown pages: GitHub's, so that the links the pages carry for GitHub
(``guide.md#dsa-on-your-own-rnn-data``) resolve on the site too, and a figure's section of the
results page as ``fig6``, ``figs1``: the anchor that ``figures.report`` writes before each section
(linked as ``results.md#fig6``)."""
from __future__ import annotations

import re

from myst_parser.slugs import github_slugify

__all__ = ["heading_slug"]

_FIGURE = re.compile(r"Figure (S?\d+):")


def heading_slug(title: str) -> str:
    """``"Figure S1: Butterfly transfer"`` -> ``"figs1"``; any other title as GitHub makes it.

    >>> heading_slug("Figure S1: Butterfly"), heading_slug("Coming from dsa-metric")
    ('figs1', 'coming-from-dsa-metric')
    """
    figure = _FIGURE.match(title)
    return f"fig{figure.group(1).lower()}" if figure else github_slugify(title)
