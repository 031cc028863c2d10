"""Helpers the tests that start processes share: a free loopback port, and an environment without the user's."""

from __future__ import annotations

import os
import socket

DROPPED = {"PY", "MLFLOW_TRACKING_URI", "STUDY_RESULTS_DIR", "MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES", "RAY_ADDRESS"}
"""the user's interpreter for make, tracking URI, results folder and cluster, and the make state of an enclosing `make test`"""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def clean_env(**extra: str) -> dict:
    """This process's environment without DROPPED, plus `extra`."""
    return {**{k: v for k, v in os.environ.items() if k not in DROPPED}, **extra}
