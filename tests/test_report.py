"""The reproduction pages are what the numbers report generates: nothing in them is typed by hand."""
from __future__ import annotations

import json

from figures import report

ROWS = json.loads((report.DOCS / "numbers.json").read_text())


def test_the_results_page_is_generated_from_the_shipped_numbers():
    assert (report.DOCS / "results.md").read_text() == report.results_page(ROWS)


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
