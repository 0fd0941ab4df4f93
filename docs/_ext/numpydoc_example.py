"""A docstring's ``Example`` section read as numpydoc's ``Examples``.

The project's docstrings head a single example ``Example``; numpydoc knows only ``Examples`` and
would drop the section. This extension renames the heading before numpydoc reads the docstring.
"""
from __future__ import annotations

from typing import Any

__all__ = ["rename_example_heading", "setup"]


def rename_example_heading(app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    """``Example`` over a line of dashes becomes ``Examples`` (in place, as autodoc expects).

    >>> lines = ["Sum.", "", "Example", "-------", ">>> 1 + 1", "2"]
    >>> rename_example_heading(None, "function", "f", None, None, lines)
    >>> lines[2:4]
    ['Examples', '--------']
    """
    for i in range(len(lines) - 1):
        if lines[i].strip() == "Example" and set(lines[i + 1].strip()) == {"-"}:
            indent = lines[i][: len(lines[i]) - len(lines[i].lstrip())]
            lines[i], lines[i + 1] = f"{indent}Examples", f"{indent}--------"


def setup(app: Any) -> dict[str, Any]:
    app.connect("autodoc-process-docstring", rename_example_heading, priority=100)  # before numpydoc (500)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
