import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.fixture(autouse=True)
def _isolated_tracking(monkeypatch):
    """Tests choose their own store; a user's MLFLOW_TRACKING_URI must not leak in."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("STUDY_RESULTS_DIR", raising=False)


@pytest.fixture(scope="session")
def job_python(tmp_path_factory) -> str:
    """The interpreter for the jobs a test starts (make's PY): a caller of this worker's warm server
    (tests/prefork.py), or this interpreter with STUDY_TESTS_COLD=1. The server is stopped by its
    process group at the end of the session, whatever happened."""
    if os.environ.get("STUDY_TESTS_COLD") == "1":
        yield sys.executable
        return
    path = tmp_path_factory.mktemp("prefork") / "socket"
    if len(os.fsencode(path)) > 100:  # past what a Unix socket's address can hold
        yield sys.executable
        return
    server = subprocess.Popen([sys.executable, str(HERE / "prefork.py"), "serve", str(path)], stdout=subprocess.PIPE,
                              text=True, start_new_session=True)
    try:
        started = select.select([server.stdout], [], [], 180)[0]  # imports, and a first font cache
        assert started and server.stdout.readline().strip() == "ready", "the prefork server did not start"
        os.environ["STUDY_PREFORK_SOCKET"], os.environ["STUDY_PREFORK_PYTHON"] = str(path), sys.executable
        yield str(HERE / "prefork-python")
    finally:
        os.environ.pop("STUDY_PREFORK_SOCKET", None)
        try:
            os.killpg(server.pid, signal.SIGKILL)  # the server and any job still running
        except ProcessLookupError:
            pass
        server.wait()
