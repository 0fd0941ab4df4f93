"""The reproduction pages are what the numbers report generates: nothing in them is typed by hand."""
from __future__ import annotations

import json

from figures import report

ROWS = json.loads((report.DOCS / "numbers.json").read_text())


def test_each_figure_page_and_the_index_are_generated_from_the_shipped_numbers():
    results = report.DOCS / "results"
    assert (results / "index.md").read_text() == report.results_index(ROWS)
    pages = report.figure_pages(ROWS, (report.DOCS / "findings.in.md").read_text())
    assert {spec.name for spec in report.FIGURES} <= set(pages)  # every registered figure has its page
    for fig, page in pages.items():
        assert (results / f"{report._page_name(fig)}.md").read_text() == page, f"{fig}: run python -m figures.report"
    assert sorted(p.stem for p in results.glob("*.md")) == sorted(["index"] + [report._page_name(f) for f in pages])


def test_a_figure_page_holds_its_caption_its_numbers_and_the_findings_that_name_it():
    template = "## Tracking (Figures 2, 3)\n\nours {{%s}}.\n\n## Elsewhere (Figure 6)\n\nnot here.\n" % ROWS[0]["id"]
    fig3_rows = [r for r in ROWS if r["figure"] == "fig3"]
    page = report.figure_pages(ROWS, template)["fig3"]
    assert "### Panels" in page  # the caption, from the module's docstring
    assert "### Tracking (Figures 2, 3)" in page and "not here" not in page
    assert report.format_value(ROWS[0]["ours"]) in page
    for r in fig3_rows:
        assert f"(`{r['id']}`)" in page and report.format_value(r["ours"]) in page
    assert report.figures_discussed("Compositional transfer (Figures 6, S1, S2, S4)") == ["fig6", "figS1", "figS2", "figS4"]
    assert report.figures_discussed("Tracking against transfer over training") == []


def test_the_readme_glance_block_is_generated_from_the_shipped_numbers():
    readme = (report.REPO / "README.md").read_text()
    assert readme == report.update_readme(readme, ROWS)
    block = readme.split(report.START)[1].split(report.END)[0]
    for key, label in report.GLANCE:
        row = next(r for r in ROWS if r["id"] == key)
        assert label in block and report.format_value(row["ours"]) in block


def test_the_glance_block_changes_when_a_number_does():
    readme = (report.REPO / "README.md").read_text()
    edited = [dict(r, ours=123.0) if r["id"] == report.GLANCE[0][0] else r for r in ROWS]
    assert report.update_readme(readme, edited) != readme


def test_the_findings_page_is_its_template_filled_from_the_shipped_numbers():
    template = (report.DOCS / "findings.in.md").read_text()
    assert "{{" in template  # its numbers are placeholders
    assert (report.DOCS / "findings.md").read_text() == report.render_template(template, ROWS)
