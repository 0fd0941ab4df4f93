"""The documentation site builds with warnings as errors, running every example of the gallery; every
relative link and image of the built pages resolves; it shows the numbers report's numbers; and a
headless browser loads it (where a chromium is installed)."""
from __future__ import annotations

import contextlib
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


def test_each_figure_page_of_the_site_shows_every_number_of_its_figure(site):
    rows = json.loads((report.DOCS / "numbers.json").read_text())
    missing = []
    for r in rows:
        page = site / "results" / f"{report._page_name(r['figure'])}.html"
        text = re.sub(r"<[^>]+>", " ", page.read_text(encoding="utf-8"))
        if f" {report.format_value(r['ours'])} " not in text or f" {r['id']} " not in text:
            missing.append(r["id"])
    assert missing == []


def _browser() -> tuple[str, str] | None:
    """A chromium and its chromedriver, where both are installed (Debian: chromium, chromium-driver)."""
    browser = next((path for path in map(shutil.which, BROWSERS) if path), None)
    driver = shutil.which("chromedriver")
    return (browser, driver) if browser and driver else None


needs_browser = pytest.mark.skipif(
    _browser() is None, reason=f"no headless chromium with chromedriver found (looked for {', '.join(BROWSERS)} "
    "and chromedriver; Debian: apt-get install chromium chromium-driver)")


@pytest.fixture(scope="module")
def gallery(tmp_path_factory) -> Path:
    """``make_all``'s ``index.html`` gallery, for the figure that renders in seconds."""
    from figures import make_all

    out = tmp_path_factory.mktemp("gallery")
    assert make_all.main(["--only", "fig1", "--out", str(out), "--cache", str(out / "cache"), "--quiet"]) == 0
    return out / "index.html"


@contextlib.contextmanager
def _chrome(profile: Path):
    """A headless chromium driven by selenium, logging the pages' console."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is in the test extra")
    browser, driver_path = _browser()
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 f"--user-data-dir={profile}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=options, service=webdriver.ChromeService(executable_path=driver_path))
    try:
        yield driver
    finally:
        driver.quit()


def _visit(driver, page: Path) -> list[str]:
    """Load ``page`` in the browser; what is wrong with it as a person would see it: console errors,
    images that did not render, links to files that are not there."""
    driver.get(page.as_uri())
    problems = [f"console: {entry['message']}" for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]
    broken = driver.execute_script(
        "return Array.from(document.images).filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src)")
    problems += [f"image not rendered: {src}" for src in broken]
    for href in driver.execute_script("return Array.from(document.links).map(a => a.href)"):
        parts = urlsplit(href)
        if parts.scheme == "file" and not Path(unquote(parts.path)).exists():
            problems.append(f"link to a missing file: {href}")
    if not driver.execute_script("return document.body && document.body.innerText.trim().length"):
        problems.append("an empty page")
    return problems


@needs_browser
def test_a_headless_browser_loads_the_site_and_the_figure_gallery(site, gallery, tmp_path):
    pages = [site / "index.html", site / "guide.html", site / "findings.html", site / "methods_dsa.html",
             site / "performance.html", site / "auto_examples" / "index.html", site / "api" / "index.html"]
    pages += sorted((site / "results").glob("*.html")) + [gallery]
    with _chrome(tmp_path / "profile") as driver:
        problems = {str(page): _visit(driver, page) for page in pages}
        shown = driver.execute_script("return document.images.length")  # the gallery, visited last
    assert {page: p for page, p in problems.items() if p} == {}
    assert shown >= 1, "the gallery shows no figure"


@needs_browser
def test_the_browser_check_catches_a_missing_image_a_dead_link_and_a_script_error(tmp_path):
    page = tmp_path / "bad.html"
    page.write_text('<html><body><p>text</p><img src="nope.png"><a href="gone.html">x</a>'
                    "<script>undefined_function()</script></body></html>")
    with _chrome(tmp_path / "profile") as driver:
        problems = _visit(driver, page)
    assert any(p.startswith("image not rendered") for p in problems)
    assert any(p.startswith("link to a missing file") for p in problems)
    assert any("undefined_function" in p for p in problems)
