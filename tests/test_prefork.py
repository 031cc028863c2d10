"""The suite's warm interpreter (tests/prefork.py) behaves as a cold `python -m` would: the same
output, exit status, signals and death, and the same training run bit for bit."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import helpers

PROBE = '''
import json, os, signal, sys, time
what = sys.argv[1]
print(json.dumps({"argv": sys.argv[1:], "cwd": os.getcwd(), "path0": sys.path[0], "marker": os.environ.get("MARKER"),
                  "telemetry": os.environ.get("MLFLOW_DISABLE_TELEMETRY")}), flush=True)
if what == "code":
    sys.exit(3)
if what == "message":
    sys.exit("a message for stderr")
if what == "raise":
    raise ValueError("the probe failed")
if what == "signal-self":
    os.kill(os.getpid(), signal.SIGTERM)
if what == "stdin":
    print(sys.stdin.read().upper())
if what in ("wait", "handle"):
    if what == "handle":
        signal.signal(signal.SIGTERM, lambda *_: (print("got SIGTERM", flush=True), sys.exit(0)))
    print(os.getpid(), flush=True)
    time.sleep(60)
'''


@pytest.fixture
def probe_dir(tmp_path, job_python):
    if job_python == sys.executable:
        pytest.skip("STUDY_TESTS_COLD=1: no warm interpreter to compare")
    (tmp_path / "probe.py").write_text(PROBE)
    return tmp_path


def run(python: str, what: str, cwd: Path, **kwargs) -> subprocess.CompletedProcess:
    env = helpers.clean_env(MARKER="from the caller", STUDY_PREFORK_MODULES="probe")
    env.pop("MLFLOW_DISABLE_TELEMETRY", None)
    return subprocess.run([python, "-m", "probe", what, "x y"], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=60, **kwargs)


@pytest.mark.parametrize("what", ["ok", "code", "message", "raise", "signal-self"])
def test_output_and_exit_status_are_a_cold_interpreters(probe_dir, job_python, what):
    cold, warm = run(sys.executable, what, probe_dir), run(job_python, what, probe_dir)
    assert warm.returncode == cold.returncode
    assert json.loads(warm.stdout.splitlines()[0]) == {**json.loads(cold.stdout.splitlines()[0]), "telemetry": "true"}
    assert json.loads(cold.stdout.splitlines()[0])["telemetry"] is None  # the probe imports no study module
    assert warm.stdout == cold.stdout.replace('"telemetry": null', '"telemetry": "true"')
    last = lambda text: text.strip().splitlines()[-1:]  # tracebacks differ above their last line
    assert last(warm.stderr) == last(cold.stderr)
    assert {"ok": 0, "code": 3, "message": 1, "raise": 1, "signal-self": -signal.SIGTERM}[what] == warm.returncode


def test_stdin_reaches_the_job(probe_dir, job_python):
    assert run(job_python, "stdin", probe_dir, input="hello").stdout.splitlines()[-1] == "HELLO"


def start(job_python: str, what: str, cwd: Path) -> tuple[subprocess.Popen, int]:
    env = helpers.clean_env(STUDY_PREFORK_MODULES="probe")
    caller = subprocess.Popen([job_python, "-m", "probe", what], cwd=cwd, env=env, stdout=subprocess.PIPE, text=True)
    caller.stdout.readline()
    pid = int(caller.stdout.readline())
    assert pid != caller.pid and Path(f"/proc/{pid}").exists()  # the job is a fork of the server
    return caller, pid


def gone(pid: int, seconds: float = 5) -> bool:
    """Whether process `pid` has exited (or is a zombie) within `seconds`."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            state = next(l for l in Path(f"/proc/{pid}/status").read_text().splitlines() if l.startswith("State:"))
        except (OSError, StopIteration):
            return True
        if "zombie" in state:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)


def kill_if_alive(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def test_a_signal_to_the_caller_reaches_the_job(probe_dir, job_python):
    caller, pid = start(job_python, "handle", probe_dir)
    try:
        caller.send_signal(signal.SIGTERM)
        assert caller.stdout.readline().strip() == "got SIGTERM"
        assert caller.wait(timeout=10) == 0 and gone(pid)
    finally:
        caller.kill()
        kill_if_alive(pid)


def test_a_killed_caller_takes_its_job_with_it(probe_dir, job_python):
    caller, pid = start(job_python, "wait", probe_dir)
    try:
        caller.kill()  # SIGKILL: nothing to forward, the job notices the caller is gone
        assert caller.wait(timeout=10) == -signal.SIGKILL
        assert gone(pid)
    finally:
        kill_if_alive(pid)


def test_a_warm_training_run_is_a_cold_one_bit_for_bit(tmp_path, job_python):
    if job_python == sys.executable:
        pytest.skip("STUDY_TESTS_COLD=1: no warm interpreter to compare")
    from study import tracking

    histories = []
    for python, name in ((sys.executable, "cold"), (job_python, "warm")):
        results = tmp_path / name
        done = subprocess.run([python, "-m", "study", "train", "--agent", "robust-l2", "--seed", "3", "--profile",
                               "smoke", "--episodes", "12", "--no-progress", "--results-dir", str(results)],
                              env=helpers.clean_env(), capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        receipt = json.loads((results / "smoke" / "receipts" / "train" / "robust-l2-seed3.json").read_text())
        store = tracking.client(results)
        history = {key: [m.value for m in store.get_metric_history(receipt["run_id"], key)]
                   for key in ("episode_return", "episode_length", "attack_delta_norm")}
        histories.append((history, receipt["episodes"], receipt["env_steps"]))
    assert histories[0] == histories[1] and len(histories[0][0]["episode_return"]) == 12


def test_a_server_whose_session_died_stops_with_its_jobs(tmp_path, job_python):
    """pytest killed outright (no teardown): the server notices its parent is gone and takes its
    process group, jobs included, with it."""
    if job_python == sys.executable:
        pytest.skip("STUDY_TESTS_COLD=1: no warm interpreter")
    script = (f"import subprocess, sys, time\n"
              f"s = subprocess.Popen([sys.executable, {str(Path(__file__).parent / 'prefork.py')!r}, 'serve', "
              f"{str(tmp_path / 'socket')!r}], stdout=subprocess.PIPE, text=True, start_new_session=True)\n"
              f"print(s.stdout.readline().strip(), s.pid, flush=True)\n"
              f"time.sleep(300)\n")
    session = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    server = None
    try:
        ready, server = session.stdout.readline().split()
        assert ready == "ready"
        session.kill()
        session.wait()
        assert gone(int(server), 10)
    finally:
        session.kill()
        if server is not None:
            kill_if_alive(int(server))
