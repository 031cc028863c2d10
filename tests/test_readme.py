"""The documents' numbers come from generated files: each table the README and the pages under
docs/ and results/ show is a quote, line for line, of a file the pipeline wrote and the
repository commits, between

    <!-- quote: results/paper/findings.md -->
    ...
    <!-- end quote -->

so a rerun that changes a committed table fails here until the README quotes the new one."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUOTE = re.compile(r"<!-- quote: (?P<path>\S+) -->\n(?P<body>.*?)<!-- end quote -->", re.S)


def quotes(text: str) -> list[tuple[str, list[str]]]:
    return [(m["path"], [line for line in m["body"].splitlines() if line.strip()]) for m in QUOTE.finditer(text)]


def test_quotes_are_parsed_and_checked():
    text = "a\n<!-- quote: x.md -->\n| 1 |\n\n| 2 |\n<!-- end quote -->\nb\n"
    assert quotes(text) == [("x.md", ["| 1 |", "| 2 |"])]


DOCUMENTS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")),
             *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "results").glob("*/README.md"))]


def test_every_quoted_line_is_in_the_generated_file():
    quoted = {}
    for document in DOCUMENTS:
        text = (ROOT / document).read_text()
        found = quotes(text)
        assert text.count("<!-- quote:") == len(found), f"{document}: a quote block without its end marker"
        for path, lines in found:
            source = set((ROOT / path).read_text().splitlines())
            missing = [line for line in lines if line not in source]
            assert not missing, f"{document} quotes lines that {path} does not hold: {missing[:3]}"
            quoted.setdefault(path, set()).add(document)
    # once the paper study's pages are committed, the README shows their answer and docs/results.md the rest
    assert "README.md" in quoted.get("results/paper/findings.md", set())
    for path in ("results/paper/summary.md", "results/paper/sweep.md"):
        if (ROOT / path).exists():
            assert "docs/results.md" in quoted.get(path, set()), path
