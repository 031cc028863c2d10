"""Help that cannot drift: the command lines' and make's help name every command and profile from the
lists that define them (study.config.PROFILES, the parsers' own subcommands)."""

from __future__ import annotations

import contextlib
import io
import re
import subprocess
from pathlib import Path

import pytest

from analysis.cli import make_parser as analysis_parser
from helpers import clean_env
from study.cli import make_parser as study_parser
from study.config import PROFILES

ROOT = Path(__file__).resolve().parent.parent


def _help(parser, *argv: str) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        parser.parse_args([*argv, "--help"])
    return " ".join(out.getvalue().split())  # argparse wraps lines; compare the words


def _commands(parser) -> list[str]:
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return list(action.choices)


@pytest.mark.parametrize("parser", [study_parser, analysis_parser])
def test_the_top_help_names_no_list_of_its_own(parser):
    text = _help(parser())
    assert "{" + ",".join(_commands(parser())) + "}" in text.replace(" ", "")
    description = parser().description
    assert "{" not in description  # the commands are argparse's list, not a copy in the description


def test_the_analysis_help_describes_every_command():
    epilog = analysis_parser().epilog
    described = set(re.findall(r"^  ([a-z-]+) ", epilog, flags=re.M))
    assert set(_commands(analysis_parser())) <= described | {"snapshot"}, set(_commands(analysis_parser())) - described


@pytest.mark.parametrize("command", ["train", "status", "evaluate", "export", "import", "import-chainerrl"])
def test_every_profile_is_offered_once(command):
    subparsers = next(a for a in study_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    flag = next(a for a in subparsers.choices[command]._actions if a.dest == "profile")
    offered = flag.help.split("(default")[0]
    for profile in PROFILES:
        assert len(re.findall(rf"(?<![\w-]){re.escape(profile)}(?![\w-])", offered)) == 1, (command, profile, offered)


def test_makes_usage_line_names_every_profile():
    done = subprocess.run(["make", "-C", str(ROOT), "--no-print-directory", "help"], env=clean_env(),
                          capture_output=True, text=True, check=True)
    usage = "\n".join(done.stdout.splitlines()[:2])
    for profile in PROFILES:
        assert re.search(rf"[=|]{re.escape(profile)}[|)\]]", usage), profile
