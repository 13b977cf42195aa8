"""The committed reports render: a table whose separator or a row has a cell fewer or more than
its header is shown by GitHub as plain text (bench/ROBOSUITE.md's table was, for a session)."""

from __future__ import annotations

from conftest import ROOT

from bench.lib.markdown import malformed


def test_every_table_in_the_readme_and_the_bench_reports_is_well_formed():
    reports = [ROOT / "README.md", *sorted((ROOT / "bench").glob("*.md"))]
    assert len(reports) >= 4
    bad = {path.name: malformed(path.read_text()) for path in reports}
    assert not any(bad.values()), bad


def test_a_separator_a_cell_short_is_found():
    good = "| a | b |\n|---|---:|\n| 1 | 2 \\| 3 |\n"
    assert malformed(good) == []
    assert malformed("| a | b |\n|---|\n| 1 | 2 |\n\ntext\n") == ["| a | b |"]
