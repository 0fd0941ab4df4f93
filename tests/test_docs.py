"""The documentation site builds with warnings as errors, running every example of the gallery; every
relative link and image of the built pages resolves; it shows the numbers report's numbers; and a
headless browser loads it (where a chromium is installed)."""
from __future__ import annotations

import html.parser
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

from cabra_analysis import rank
from figures import report
from figures.paths import OUT_DIR

for _module in ("sphinx", "numpydoc", "myst_parser", "sphinx_gallery", "pydata_sphinx_theme"):
    pytest.importorskip(_module, reason='the docs extra is not installed: pip install -e ".[docs]"')

ROOT = Path(__file__).resolve().parent.parent
#: what the site is built from (conf.py reads ../examples; the changelog page includes ../CHANGELOG.md)
SOURCES = ("docs", "examples", "CHANGELOG.md")
#: written into docs/ by a build in place; a copy starts without them
GENERATED = ("generated", "auto_examples", "sg_execution_times.rst", "_build")
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome", "headless_shell")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The site, built from a copy of its sources (so the build writes nothing into the checkout and
    every example runs, none reused from an earlier build)."""
    tmp = tmp_path_factory.mktemp("site")
    for name in SOURCES:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, tmp / name, ignore=shutil.ignore_patterns(*GENERATED))
        else:
            shutil.copy2(source, tmp / name)
    env = {k: v for k, v in os.environ.items() if k != "CABRA_DOCS_FAST"}
    env["OMP_NUM_THREADS"] = "1"
    out = tmp / "html"
    run = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                          str(tmp / "docs"), str(out)], cwd=tmp, env=env, capture_output=True, text=True,
                         timeout=1800)
    assert run.returncode == 0, f"the docs build failed:\n{run.stderr[-6000:]}"
    return out


class _Links(html.parser.HTMLParser):
    """The ids a page defines and the href/src values it links to."""

    def __init__(self) -> None:
        super().__init__()
        self.ids: set[str] = set()
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for key, value in attrs:
            if key in ("id", "name") and value:
                self.ids.add(value)
            if key in ("href", "src") and value is not None and not (tag == "a" and key == "name"):
                self.links.append(value)


def _parse(page: Path) -> _Links:
    parser = _Links()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


def broken_links(root: Path) -> list[str]:
    """Every relative href/src of every page under ``root`` that names no file, or no id in its page
    (``_static/`` holds the theme's files, templates among them, not pages)."""
    pages = {page: _parse(page) for page in root.rglob("*.html") if "_static" not in page.relative_to(root).parts}
    broken = []
    for page, parsed in pages.items():
        for link in parsed.links:
            parts = urlsplit(link)
            if parts.scheme or parts.netloc or link.startswith(("mailto:", "javascript:", "data:")):
                continue  # not a link within the site
            target = (page.parent / unquote(parts.path)).resolve() if parts.path else page.resolve()
            if target.is_dir():
                target = target / "index.html"
            where = f"{page.relative_to(root)}: {link}"
            if not target.is_file():
                broken.append(f"{where} (no file)")
            elif parts.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else _parse(target).ids
                if unquote(parts.fragment) not in ids:
                    broken.append(f"{where} (no id {parts.fragment!r})")
    return broken


def test_the_link_check_finds_a_missing_file_and_a_missing_anchor(tmp_path):
    (tmp_path / "a.html").write_text('<p id="here"><a href="b.html#gone">b</a> <a href="#here">x</a> '
                                     '<img src="missing.png"> <a href="https://example.org/x">out</a></p>')
    (tmp_path / "b.html").write_text('<h1 id="there">b</h1><a href="a.html#here">a</a>')
    assert sorted(broken_links(tmp_path)) == ["a.html: b.html#gone (no id 'gone')", "a.html: missing.png (no file)"]


def test_the_site_builds_and_every_example_runs(site):
    assert (site / "index.html").is_file()
    examples = sorted(p.stem for p in (ROOT / "examples").glob("plot_*.py"))
    assert examples, "the gallery has examples"
    for name in examples:
        page = (site / "auto_examples" / f"{name}.html").read_text(encoding="utf-8")
        assert "sphx-glr-single-img" in page or "sphx-glr-multi-img" in page, f"{name} drew no figure"
    api = site / "api" / "generated"
    for module in ("cabra_analysis.rank", "cabra_analysis.dsa", "cabra_models.persistence.zoo", "figures.registry"):
        assert (api / f"{module}.html").is_file(), f"no API page for {module}"
    page = (api / "cabra_analysis.rank.html").read_text(encoding="utf-8")  # each function's "Example" section
    assert page.count('rubric">Examples') == len(rank.__all__)  # is shown, not dropped by numpydoc


def test_every_relative_link_of_the_site_resolves(site):
    assert broken_links(site) == []


def test_the_results_page_of_the_site_shows_every_number_of_the_report(site):
    text = re.sub(r"<[^>]+>", " ", (site / "results.html").read_text(encoding="utf-8"))
    rows = json.loads((report.DOCS / "numbers.json").read_text())
    missing = [r["id"] for r in rows if f" {report.format_value(r['ours'])} " not in text]
    assert missing == []


def _browser() -> str | None:
    return next((path for path in map(shutil.which, BROWSERS) if path), None)


@pytest.mark.skipif(_browser() is None, reason=f"no headless browser found (looked for {', '.join(BROWSERS)})")
def test_a_headless_browser_loads_the_site_and_the_figure_gallery(site, tmp_path):
    pages = [site / "index.html"] + [p for p in (OUT_DIR / "index.html",) if p.is_file()]
    for page in pages:
        run = subprocess.run([_browser(), "--headless", "--disable-gpu", "--no-sandbox",
                              f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
                              "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-3000:]
        assert "<body" in run.stdout and "</html>" in run.stdout, f"{page}: no document"
        assert "Uncaught" not in run.stderr, f"{page}: a script failed:\n{run.stderr[-3000:]}"
