"""A warm interpreter for the suite's job processes: `python -m study ...` without 4 s of imports.

Every job the smoke tests start (through make or a subprocess) is a fresh Python
process that imports torch, MLflow and its SQL store before doing about a second of work; the
imports were most of the suite's time. Here a server imports those modules once, and each job is
a fork of it that runs the same `python -m study|analysis <args>` with the caller's arguments,
environment, working directory and standard streams, and exits with the status a cold process
would have (a job killed by a signal is reported as that signal).

    server:  python tests/prefork.py serve SOCKET         (the suite's conftest starts one per worker)
    caller:  tests/prefork-python -m study train ...      (what PY names; stdlib only, starts in ms)

The caller is the job as make and the tests see it: its exit status is the job's, a signal it
gets is passed on to the job, and if it dies (SIGKILL included) the job is killed at once, so a
killed make leaves no job behind. Anything other than `-m study` or `-m analysis`, or no server,
runs the real interpreter (exec), cold. STUDY_TESTS_COLD=1 makes the suite run everything cold.

The fork shares nothing with other jobs: the server runs no job code and starts no thread, torch
has not started its thread pool, Python's `random` reseeds itself in the child, and the variables
the preloaded modules set at import (os.environ.setdefault) are set again on the caller's
environment, as importing them would. What a job cannot take from its caller is what Python reads
once at start-up: PYTHONHASHSEED, PYTHONWARNINGS, PYTHONIOENCODING and -X options are the
server's (PYTHONUNBUFFERED is honoured); nothing in the study depends on them.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import sys

MODULES = ("study", "analysis")
"""the `-m` modules a server runs (STUDY_PREFORK_MODULES, space-separated, to change); any other
command runs the real interpreter"""
FORWARDED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2)
SOCKET_ENV = "STUDY_PREFORK_SOCKET"
PYTHON_ENV = "STUDY_PREFORK_PYTHON"


# --------------------------------------------------------------------------- wire format
# request: one length-prefixed JSON message {argv, cwd, env} with the caller's fds 0, 1, 2 attached;
# caller -> job: one byte per forwarded signal (its number); server -> caller: "exit N" or "signal N".


def _send_message(sock: socket.socket, payload: dict, fds: list[int]) -> None:
    data = json.dumps(payload).encode()
    socket.send_fds(sock, [struct.pack("!I", len(data)) + data], fds)


def _receive_message(sock: socket.socket) -> tuple[dict, list[int]]:
    head, fds, _, _ = socket.recv_fds(sock, 4 + 65536, 3)
    size = struct.unpack("!I", head[:4])[0]
    data = head[4:]
    while len(data) < size:
        chunk = sock.recv(size - len(data))
        if not chunk:
            raise ConnectionError("request cut short")
        data += chunk
    return json.loads(data), fds


# --------------------------------------------------------------------------- caller


def call(argv: list[str]) -> int:
    """Run `python <argv>` in a fork of the server, or exec the real interpreter."""
    python = os.environ.get(PYTHON_ENV, sys.executable)
    path = os.environ.get(SOCKET_ENV)
    modules = os.environ.get("STUDY_PREFORK_MODULES", " ".join(MODULES)).split()
    if not path or len(argv) < 2 or argv[0] != "-m" or argv[1] not in modules:
        os.execv(python, [python, *argv])
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(path)
    except OSError:
        os.execv(python, [python, *argv])
    _send_message(sock, {"argv": argv, "cwd": os.getcwd(), "env": dict(os.environ)}, [0, 1, 2])
    for number in FORWARDED_SIGNALS:  # after the request: a signal byte never precedes it
        signal.signal(number, lambda n, _frame: sock.send(bytes([n])))
    reply = b""
    while not reply.endswith(b"\n"):
        try:
            chunk = sock.recv(64)
        except InterruptedError:
            continue
        if not chunk:
            print("prefork: the server went away before the job ended", file=sys.stderr)
            return 1
        reply += chunk
    how, value = reply.decode().split()
    if how == "signal":
        signal.signal(int(value), signal.SIG_DFL)
        os.kill(os.getpid(), int(value))
    return int(value)


# --------------------------------------------------------------------------- server


def _preload() -> list[tuple[str, str, str]]:
    """Import what the jobs import; return what the imports did to os.environ, in order:
    ("default", key, value) for os.environ.setdefault, ("set", key, value) for an assignment."""
    writes: list[tuple[str, str, str]] = []
    in_setdefault = []

    def setdefault(self, key, value=None):
        writes.append(("default", key, value))
        in_setdefault.append(True)
        try:
            return original_setdefault(self, key, value)
        finally:
            in_setdefault.pop()

    def setitem(self, key, value):
        if not in_setdefault:
            writes.append(("set", key, value))
        original_setitem(self, key, value)

    original_setdefault, original_setitem = os._Environ.setdefault, os._Environ.__setitem__
    os._Environ.setdefault, os._Environ.__setitem__ = setdefault, setitem
    try:
        import matplotlib

        matplotlib.use("Agg")
        import gymnasium  # noqa: F401
        import mlflow  # noqa: F401
        import mlflow.store.tracking.sqlalchemy_store  # noqa: F401
        import pandas  # noqa: F401
        import scipy.stats  # noqa: F401
        import torch  # noqa: F401

        import analysis.cli  # noqa: F401
        import analysis.figures  # noqa: F401
        import study.cli  # noqa: F401
        import study.evaluate  # noqa: F401
        import study.jobs  # noqa: F401
        import study.train  # noqa: F401
    finally:
        os._Environ.setdefault, os._Environ.__setitem__ = original_setdefault, original_setitem
    return writes


def _environment(caller: dict[str, str], writes: list[tuple[str, str, str]]) -> dict[str, str]:
    """The caller's environment as the preloaded imports would have left it."""
    env = dict(caller)
    for how, key, value in writes:
        if how == "set" or key not in env:
            env[key] = value
    return env


_IN_JOB = False
"""True in a forked job: the server's clean-up (the socket file) is not the job's"""


class _BecomeJob(BaseException):
    """Raised in the forked child to leave the server's loop and run the job as __main__."""

    def __init__(self, conn: socket.socket, request: dict, fds: list[int]):
        self.conn, self.request, self.fds = conn, request, fds


def serve(path: str) -> None:
    """Accept callers on the Unix socket `path` until killed, or until the process that started
    this one is gone; fork one job per caller."""
    global _IN_JOB
    environ_writes = _preload()
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(64)
    listener.settimeout(0.05)
    callers: dict[int, socket.socket] = {}
    parent = os.getppid()
    print("ready", flush=True)
    while True:
        _reap(callers)
        if os.getppid() != parent:  # the test session died without stopping us: so do we, and our jobs
            if os.getpgrp() == os.getpid():
                os.killpg(os.getpid(), signal.SIGKILL)
            os._exit(1)
        try:
            conn, _ = listener.accept()
        except TimeoutError:
            continue
        conn.settimeout(None)
        try:
            request, fds = _receive_message(conn)
        except (OSError, ValueError):
            conn.close()
            continue
        pid = os.fork()
        if pid == 0:
            _IN_JOB = True
            listener.close()
            for other in callers.values():
                other.close()
            request["env"] = _environment(request["env"], environ_writes)
            raise _BecomeJob(conn, request, fds)
        for fd in fds:
            os.close(fd)
        callers[pid] = conn


def _reap(callers: dict[int, socket.socket]) -> None:
    while callers:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        conn = callers.pop(pid, None)
        if conn is None:
            continue
        reply = (f"signal {os.WTERMSIG(status)}\n" if os.WIFSIGNALED(status)
                 else f"exit {os.waitstatus_to_exitcode(status)}\n")
        try:
            conn.sendall(reply.encode())
        except OSError:
            pass  # the caller died; its job was killed with it
        conn.close()


def _run_job(job: _BecomeJob) -> None:
    """In the child: become the caller's `python -m <module> <args>`."""
    import atexit
    import io
    import runpy
    import threading

    request = job.request
    for target, fd in enumerate(job.fds):
        os.dup2(fd, target)
        os.close(fd)
    os.environ.clear()
    os.environ.update(request["env"])
    os.chdir(request["cwd"])
    unbuffered = bool(os.environ.get("PYTHONUNBUFFERED"))
    sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
    sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), line_buffering=os.isatty(1),
                                  write_through=unbuffered)
    sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), line_buffering=True, errors="backslashreplace")
    # signal dispositions need no reset: the server installs no handler, so the job has Python's own

    def watch_caller(conn: socket.socket = job.conn) -> None:
        # the caller forwards its signals as bytes; its death (EOF) kills the job, as a killed
        # process group would have
        while True:
            try:
                data = conn.recv(16)
            except OSError:
                data = b""
            if not data:
                os.kill(os.getpid(), signal.SIGKILL)
            for number in data:
                os.kill(os.getpid(), number)

    threading.Thread(target=watch_caller, daemon=True).start()
    module, args = request["argv"][1], request["argv"][2:]
    sys.path[0] = request["cwd"]  # as `python -m` puts it, instead of this file's folder
    sys.argv = [module, *args]
    sys.orig_argv = [sys.executable, *request["argv"]]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as done:
        code = _exit_code(done.code)
    except KeyboardInterrupt:
        code = -signal.SIGINT  # a cold interpreter dies of the SIGINT it got
    except BaseException:
        sys.excepthook(*sys.exc_info())
        code = 1
    # The interpreter's own shutdown, minus tearing down the modules (a second of garbage
    # collection that has nothing to flush): threads joined, atexit run, streams flushed.
    threading._shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    if code < 0:
        signal.signal(-code, signal.SIG_DFL)
        os.kill(os.getpid(), -code)
    os._exit(code)


def _exit_code(code) -> int:
    """What the interpreter exits with for `sys.exit(code)`."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "serve":
        try:
            serve(sys.argv[2])
        except _BecomeJob as become:
            job = become  # run outside the handler, so a job's traceback is its own
        else:
            return
        finally:
            if not _IN_JOB and os.path.exists(sys.argv[2]):
                os.unlink(sys.argv[2])
        _run_job(job)
        return
    sys.exit(call(sys.argv[1:]))


if __name__ == "__main__":
    main()
