"""docs/RESULTS.md sections: each command rewrites only its own part."""

from pathlib import Path

import pytest

from onboard.harness.eval.results_doc import read_section, write_section


def test_sections_are_replaced_in_place_and_others_kept(tmp_path: Path) -> None:
    doc = tmp_path / "RESULTS.md"
    write_section(doc, "eval", "## Simulator\n\nAPE 0.30 m\n")
    write_section(doc, "perception-real", "## Real imagery\n\nrecall 0.61\n")
    write_section(doc, "eval", "## Simulator\n\nAPE 0.25 m\n")
    text = doc.read_text()
    assert text.startswith("# OASIS results\n")
    assert "APE 0.30" not in text and "APE 0.25 m" in text
    assert "recall 0.61" in text
    assert text.index("Simulator") < text.index("Real imagery"), "sections keep their first order"
    assert read_section(doc, "perception-real") == "## Real imagery\n\nrecall 0.61\n"
    assert read_section(doc, "missing") is None


def test_a_page_without_sections_is_replaced(tmp_path: Path) -> None:
    doc = tmp_path / "RESULTS.md"
    doc.write_text("# OASIS evaluation results\n\nold single page\n")
    write_section(doc, "eval", "new")
    text = doc.read_text()
    assert "old single page" not in text and read_section(doc, "eval") == "new\n"


def test_section_names_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_section(tmp_path / "R.md", "Bad Name", "x")
