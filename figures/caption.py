"""A figure's caption: its module's docstring, up to its Examples, read once and written as HTML
(the gallery ``make_all`` writes) or as Markdown (the figure's page of the reproduction report).

A figure module's docstring is written like this (numpydoc's underlined headings)::

    Figure 6 (``fig:transfer``): out-of-distribution two-petal transfer, soft policy.

    What the figure shows, in a paragraph or two.

    Panels
    ------
    A
        The target path ...

    Choices where the paper is silent
    ---------------------------------
    - Reach direction 0, ...

:func:`caption_blocks` turns it into blocks: the lead (the first paragraph), headings, lists (lines
that start with ``-``), panel entries (a short unindented line, then indented text), plain
paragraphs and literal blocks (indented lines after a paragraph ending in ``::``, such as the
command that makes a figure's input). :func:`caption_html` and :func:`caption_markdown` write
those blocks.

Examples
--------
>>> doc = "Title.\\n\\nPanels\\n------\\nA\\n    The ``x``.\\n\\nChoices\\n-------\\n- one\\n"
>>> [kind for kind, _ in caption_blocks(doc)]
['lead', 'heading', 'entry', 'heading', 'list']
>>> print(caption_markdown(doc))
**Title.**
<BLANKLINE>
#### Panels
<BLANKLINE>
- **A**: The `x`.
<BLANKLINE>
#### Choices
<BLANKLINE>
- one
>>> print(caption_markdown("Title.\\n\\nMade by::\\n\\n    make it\\n        --now\\n"))
**Title.**
<BLANKLINE>
Made by:
<BLANKLINE>
```bash
make it
    --now
```
"""
from __future__ import annotations

import html
import re
import textwrap
from typing import Any

__all__ = ["caption_blocks", "caption_html", "caption_markdown"]

Block = tuple[str, Any]


def _without_examples(doc: str) -> str:
    return re.split(r"\n(?:Examples?|Example)\n-+\n", "\n" + doc.strip("\n"), maxsplit=1)[0]


def _list_items(lines: list[str]) -> list[str]:
    items: list[list[str]] = []
    for line in lines:
        if line.lstrip().startswith("- "):
            items.append([line.lstrip()[2:].strip()])
        elif line.strip() and items:
            items[-1].append(line.strip())
    return [" ".join(item).strip() for item in items]


def _entries(lines: list[str]) -> list[Block]:
    """Panel entries (a short unindented line, then indented text) and plain paragraphs (the
    lines between them, joined)."""
    blocks: list[Block] = []
    for i, line in enumerate(lines):
        follows_indented = i + 1 < len(lines) and lines[i + 1].startswith(" ")
        if line and not line.startswith(" ") and len(line.split()) <= 4 and follows_indented:
            blocks.append(("entry", (line.strip(), "")))
        elif blocks and (blocks[-1][0] == "entry" and line.startswith(" ") or blocks[-1][0] == "paragraph"):
            kind, value = blocks[-1]
            if kind == "entry":
                blocks[-1] = (kind, (value[0], f"{value[1]} {line.strip()}".strip()))
            else:
                blocks[-1] = (kind, f"{value} {line.strip()}")
        else:
            blocks.append(("paragraph", line.strip()))
    return blocks


def _end_literal_marker(block: Block) -> Block:
    """``block`` with its closing ``::`` written as the ``:`` it reads as."""
    kind, value = block
    if kind == "entry":
        return kind, (value[0], value[1][:-1])
    if kind == "list":
        return kind, [*value[:-1], value[-1][:-1]]
    return kind, value[:-1]


def _text_of(block: Block) -> str:
    kind, value = block
    return value[1] if kind == "entry" else value[-1] if kind == "list" else value


def caption_blocks(doc: str) -> list[Block]:
    """The blocks of a figure module's docstring, up to its Examples: ``("lead", text)``,
    ``("heading", text)``, ``("list", [item, ...])``, ``("entry", (head, text))``,
    ``("paragraph", text)`` and ``("code", text)``, the text as written (reST literals kept)."""
    blocks: list[Block] = []
    for paragraph in (p for p in re.split(r"\n\s*\n", _without_examples(doc)) if p.strip()):
        lines = paragraph.split("\n")
        literal = blocks and _text_of(blocks[-1]).endswith("::")
        if literal and all(x.startswith(" ") or not x.strip() for x in lines):
            blocks[-1] = _end_literal_marker(blocks[-1])
            blocks.append(("code", textwrap.dedent(paragraph).strip("\n")))
            continue
        if len(lines) >= 2 and lines[1].strip() and set(lines[1].strip()) <= {"-", "="}:
            blocks.append(("heading", lines[0].strip()))
            lines = lines[2:]
            if not lines:
                continue
        if not blocks:
            blocks.append(("lead", " ".join(x.strip() for x in lines if x.strip())))
        elif lines[0].lstrip().startswith("- "):
            blocks.append(("list", _list_items(lines)))
        else:
            blocks.extend(_entries(lines))
    return blocks


def _role_text(role: str, target: str) -> str:
    """A module by its dotted name, anything else (a function, a class) by its own name."""
    return target if role == "mod" else target.split(".")[-1]


def _inline_html(text: str) -> str:
    """Escape ``text`` and turn reST literals and roles into ``<code>``."""
    text = html.escape(text, quote=False)
    text = re.sub(r":(\w+):`~?([^`]+)`", lambda m: f"<code>{_role_text(*m.groups())}</code>", text)
    text = re.sub(r"``([^`]+)``", r"<code>\1</code>", text)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", text)


def _inline_markdown(text: str) -> str:
    """reST literals and roles as Markdown code; outside code, the characters Markdown would read
    as markup (``*``, ``<``, ``|``, ``[``) escaped."""
    text = re.sub(r":(\w+):`~?([^`]+)`", lambda m: f"``{_role_text(*m.groups())}``", text)
    parts = re.split(r"(``[^`]+``|`[^`]+`)", text)
    out = []
    for i, part in enumerate(parts):
        if i % 2:
            out.append(f"`{part.strip('`')}`")
        else:
            out.append(re.sub(r"([*<|\[\]])", r"\\\1", part))
    return "".join(out)


def caption_html(doc: str) -> str:
    """A figure module's docstring as HTML: the lead in bold, ``<h4>`` headings, lists and panel
    entries.

    Examples
    --------
    >>> print(caption_html("Title.\\n\\nPanels\\n------\\nA\\n    The ``x``.\\n\\nChoices\\n-------\\n- one\\n"))
    <p class="lead">Title.</p>
    <h4>Panels</h4>
    <p><b>A</b> The <code>x</code>.</p>
    <h4>Choices</h4>
    <ul><li>one</li></ul>
    """
    out: list[str] = []
    for kind, value in caption_blocks(doc):
        if kind == "lead":
            out.append(f'<p class="lead">{_inline_html(value)}</p>')
        elif kind == "heading":
            out.append(f"<h4>{_inline_html(value)}</h4>")
        elif kind == "list":
            out.append("<ul>" + "".join(f"<li>{_inline_html(x)}</li>" for x in value) + "</ul>")
        elif kind == "entry":
            head, text = value
            out.append(f"<p><b>{_inline_html(head)}</b> {_inline_html(text)}</p>")
        elif kind == "code":
            out.append(f"<pre><code>{html.escape(value, quote=False)}</code></pre>")
        else:
            out.append(f"<p>{_inline_html(value)}</p>")
    return "\n".join(out)


def caption_markdown(doc: str) -> str:
    """A figure module's docstring as Markdown: the lead in bold, ``####`` headings, lists, and each
    panel entry as a list item ``- **A**: text``."""
    out: list[str] = []
    for kind, value in caption_blocks(doc):
        if kind == "lead":
            out.append(f"**{_inline_markdown(value)}**")
        elif kind == "heading":
            out.append(f"#### {_inline_markdown(value)}")
        elif kind == "list":
            out.append("\n".join(f"- {_inline_markdown(x)}" for x in value))
        elif kind == "entry":
            head, text = value
            item = f"- **{_inline_markdown(head)}**: {_inline_markdown(text)}"
            if out and out[-1].startswith("- **"):  # consecutive entries are one list
                out[-1] += "\n" + item
            else:
                out.append(item)
        elif kind == "code":
            out.append(f"```bash\n{value}\n```")
        else:
            out.append(_inline_markdown(value))
    return "\n\n".join(out)
