"""The documents' quotes of generated tables, brought up to date after a rerun.

Every table the README and the pages under docs/ and results/ show is a quote, line for line, of a
file the pipeline wrote (tests/test_readme.py checks it), between

    <!-- quote: results/paper/findings.md -->
    ...
    <!-- end quote -->

After a rerun changes a quoted file, `python -m analysis.requote` replaces each quoted line that the
file no longer holds by the file's line for the same row: the table row with as many cells that
agrees with it on the most leading cells (a row's name, its projection, its rule), when exactly one
row agrees best and on one cell at least. A line it cannot place (a row the file dropped, a line of
prose) is listed and left as it is, for a person to decide; the prose around a quote is never
touched. `--check` only lists what would change.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUOTE = re.compile(r"<!-- quote: (?P<path>\S+) -->\n(?P<body>.*?)<!-- end quote -->", re.S)


def documents(root: Path = ROOT) -> list[str]:
    """The documents whose quotes are checked: the README, docs/*.md and results/*/README.md."""
    return ["README.md", *sorted(str(p.relative_to(root)) for p in (root / "docs").glob("*.md")),
            *sorted(str(p.relative_to(root)) for p in (root / "results").glob("*/README.md"))]


def quotes(text: str) -> list[tuple[str, list[str]]]:
    """[(quoted file, its quoted non-blank lines)] of a document, in order."""
    return [(m["path"], [line for line in m["body"].splitlines() if line.strip()]) for m in QUOTE.finditer(text)]


def cells(line: str) -> list[str] | None:
    """The cells of a markdown table row ('| a | b |' -> ['a', 'b']); None for any other line."""
    stripped = line.strip()
    if not (stripped.startswith("|") and stripped.endswith("|") and len(stripped) > 1):
        return None
    return [cell.strip() for cell in stripped[1:-1].split("|")]


def matching_line(stale: str, source: list[str]) -> str | None:
    """The line of `source` for the row `stale` quoted: the one table row with as many cells that
    shares the most leading cells with it (one at least); None if there is none or a tie."""
    quoted = cells(stale)
    if quoted is None:
        return None
    best, found = 0, []
    for line in source:
        row = cells(line)
        if row is None or len(row) != len(quoted):
            continue
        shared = next((i for i, (a, b) in enumerate(zip(quoted, row)) if a != b), len(row))
        if shared > best:
            best, found = shared, [line]
        elif shared == best and shared:
            found.append(line)
    return found[0] if best and len(found) == 1 else None


@dataclass(frozen=True)
class Requoted:
    text: str
    """the document with every placeable stale line replaced"""
    replaced: list[tuple[str, str, str]]
    """(quoted file, old line, new line)"""
    unplaced: list[tuple[str, str]]
    """(quoted file, stale line no row of the file matches)"""


def requote(text: str, read_source) -> Requoted:
    """`text` with its quotes brought up to date; read_source(path) -> the quoted file's lines."""
    replaced, unplaced = [], []

    def one_block(match: re.Match) -> str:
        path = match["path"]
        source = read_source(path)
        present = set(source)
        lines = []
        for line in match["body"].splitlines():
            if not line.strip() or line in present:
                lines.append(line)
                continue
            new = matching_line(line, source)
            if new is None:
                unplaced.append((path, line))
                lines.append(line)
            else:
                replaced.append((path, line, new))
                lines.append(new)
        return f"<!-- quote: {path} -->\n" + "".join(f"{line}\n" for line in lines) + "<!-- end quote -->"

    return Requoted(QUOTE.sub(one_block, text), replaced, unplaced)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m analysis.requote", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="list what would change and write nothing "
                        "(exit status 1 if anything is stale)")
    args = parser.parse_args(argv)
    stale = False
    for document in documents(ROOT):
        path = ROOT / document
        text = path.read_text()
        try:
            result = requote(text, lambda quoted: (ROOT / quoted).read_text().splitlines())
        except FileNotFoundError as error:
            print(f"{parser.prog}: error: {document} quotes a missing file: {error.filename}", file=sys.stderr)
            return 2
        for quoted, old, new in result.replaced:
            print(f"{document}: {quoted}:\n  - {old}\n  + {new}")
        for quoted, old in result.unplaced:
            print(f"{document}: {quoted}: no row of it matches, left as it is:\n  ? {old}")
        stale = stale or bool(result.replaced or result.unplaced)
        if result.replaced and not args.check:
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(result.text)
            tmp.replace(path)  # a document is rewritten whole or not at all
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
