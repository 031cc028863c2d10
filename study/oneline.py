"""argparse for the study's two command lines: a bad flag is one line naming it, exit status 2."""

from __future__ import annotations

import argparse


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse prints the whole usage; one line is enough
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")
