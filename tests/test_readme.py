"""The documents' numbers come from generated files: each table the README and the pages under
docs/ and results/ show is a quote, line for line, of a file the pipeline wrote and the
repository commits, between

    <!-- quote: results/paper/findings.md -->
    ...
    <!-- end quote -->

so a rerun that changes a committed table fails here until the documents quote the new one
(`python -m analysis.requote` brings them up to date, analysis/requote.py)."""

from pathlib import Path

from analysis.requote import documents, matching_line, quotes, requote

ROOT = Path(__file__).resolve().parents[1]


def test_quotes_are_parsed_and_checked():
    text = "a\n<!-- quote: x.md -->\n| 1 |\n\n| 2 |\n<!-- end quote -->\nb\n"
    assert quotes(text) == [("x.md", ["| 1 |", "| 2 |"])]


def test_every_quoted_line_is_in_the_generated_file():
    quoted = {}
    for document in documents(ROOT):
        text = (ROOT / document).read_text()
        found = quotes(text)
        assert text.count("<!-- quote:") == len(found), f"{document}: a quote block without its end marker"
        for path, lines in found:
            source = set((ROOT / path).read_text().splitlines())
            missing = [line for line in lines if line not in source]
            assert not missing, (f"{document} quotes lines that {path} does not hold: {missing[:3]} "
                                 "(python -m analysis.requote updates them)")
            quoted.setdefault(path, set()).add(document)
    # once the paper study's pages are committed, the README shows their answer and docs/results.md the rest
    assert "README.md" in quoted.get("results/paper/findings.md", set())
    for path in ("results/paper/summary.md", "results/paper/sweep.md"):
        if (ROOT / path).exists():
            assert "docs/results.md" in quoted.get(path, set()), path


PAGE = ["# page", "", "| claim | norm | value | p |", "|---|---|---|---|",
        "| hurts | l1 | 0.91 | 0.01 |", "| hurts | l2 | 0.73 | 0.02 |", "| robust | l1 | 1.38 | 0.004 |"]


def test_a_stale_row_is_replaced_by_the_row_of_the_same_name_and_nothing_else_moves():
    document = ("Prose 1.00 stays.\n<!-- quote: p.md -->\n| claim | norm | value | p |\n|---|---|---|---|\n"
                "| hurts | l2 | 0.70 | 0.03 |\n\n| robust | l1 | 1.38 | 0.004 |\n<!-- end quote -->\ntail 0.70\n")
    result = requote(document, lambda path: PAGE)
    assert result.replaced == [("p.md", "| hurts | l2 | 0.70 | 0.03 |", "| hurts | l2 | 0.73 | 0.02 |")]
    assert result.unplaced == []
    assert result.text == document.replace("| hurts | l2 | 0.70 | 0.03 |", "| hurts | l2 | 0.73 | 0.02 |")
    # what it writes passes the check it exists for, and a second pass changes nothing
    assert all(line in PAGE for _, lines in quotes(result.text) for line in lines)
    assert requote(result.text, lambda path: PAGE).text == result.text


def test_a_row_it_cannot_place_is_listed_and_left():
    assert matching_line("| gone | l3 | 0.1 | 0.5 |", PAGE) is None  # no leading cell shared
    assert matching_line("| hurts | l3 | 0.1 | 0.5 |", PAGE) is None  # two rows share 'hurts': a tie
    assert matching_line("| hurts | l1 | 0.1 |", PAGE) is None  # another shape of row
    assert matching_line("the prose 0.91", PAGE) is None
    document = "<!-- quote: p.md -->\n| hurts | l3 | 0.1 | 0.5 |\nsome prose 0.91\n<!-- end quote -->\n"
    result = requote(document, lambda path: PAGE)
    assert result.text == document and result.replaced == []
    assert result.unplaced == [("p.md", "| hurts | l3 | 0.1 | 0.5 |"), ("p.md", "some prose 0.91")]



def test_every_table_of_the_readme_and_the_docs_has_its_header_row():
    """A markdown table renders as a table only with a header row and its separator: every block of '|' lines
    in README.md and docs/*.md starts with both (a quote of some rows carries its table's header)."""
    import re

    separator = re.compile(r"^\|(\s*:?-+:?\s*\|)+\s*$")
    root = Path(__file__).resolve().parents[1]
    for document in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        lines = document.read_text().splitlines()
        for i, line in enumerate(lines):
            if line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|")):
                assert i + 1 < len(lines) and separator.match(lines[i + 1]) and not separator.match(line), \
                    f"{document.name}:{i + 1}: a table without its header row: {line[:80]}"
