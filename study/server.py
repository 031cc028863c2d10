"""A tracking server for a cluster: `mlflow server` on a PostgreSQL database (`make tracking-server`).

Both run on this machine with their data in one folder (default results/tracking-server/): the
database cluster (initialised on first use, listening on 127.0.0.1 only), the artifacts the server
serves (`--serve-artifacts`: workers need only HTTP), and the secrets, each file readable by its
owner alone. Every Ray worker talks HTTP to the server; only the server's own workers hold
database connections, and their pools are sized to stay under PostgreSQL's connection limit.

Bound to 127.0.0.1 unless --host says otherwise; a server reachable from a network lets anyone on
it write and delete runs, so another host needs --auth (MLflow's basic-auth app; the admin's name
and password come from MLFLOW_TRACKING_USERNAME / MLFLOW_TRACKING_PASSWORD, the variables the
clients send them from, and are never written to the repository).
"""

from __future__ import annotations

import argparse
import glob
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

MAX_CONNECTIONS = 100
"""PostgreSQL's connection limit (its default)"""
POOL_SIZE, MAX_OVERFLOW = 5, 5
"""connections of each server worker: MLFLOW_SQLALCHEMYSTORE_POOL_SIZE and _MAX_OVERFLOW"""
RESERVED_CONNECTIONS = 10
"""left for psql, the auth app and PostgreSQL's superuser slots"""
DATABASE, DB_USER = "mlflow", "mlflow"
LOOPBACK = "127.0.0.1"


def postgres_bindir() -> Path:
    """The newest PostgreSQL's programs: PG_BINDIR, else Debian's /usr/lib/postgresql/<version>/bin."""
    if os.environ.get("PG_BINDIR"):
        return Path(os.environ["PG_BINDIR"])
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(Path(p).parts[-3]))
    if found:
        return Path(found[-1]).parent
    if shutil.which("initdb"):
        return Path(shutil.which("initdb")).parent
    raise SystemExit("PostgreSQL not found: install it (Debian: apt-get install postgresql) or set PG_BINDIR")


def _secret(path: Path) -> str:
    """A random secret kept in `path` (mode 0600), made on first use."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as handle:
            handle.write(secrets.token_urlsafe(24))
    return path.read_text().strip()


@dataclass
class Postgres:
    """A PostgreSQL cluster in `data_dir`, listening on 127.0.0.1:port, run as `os_user` (as root: postgres)."""

    data_dir: Path
    port: int
    os_user: str | None = None
    process: subprocess.Popen | None = None

    def __post_init__(self):
        self.data_dir = Path(self.data_dir).resolve()
        if self.os_user is None and os.geteuid() == 0:
            self.os_user = "postgres"  # PostgreSQL refuses to run as root
        self.password_file = self.data_dir.parent / "postgres-password"

    @property
    def password(self) -> str:
        return _secret(self.password_file)

    def _run(self, *args: str, **kwargs) -> subprocess.CompletedProcess:
        return subprocess.run([str(postgres_bindir() / args[0]), *args[1:]], user=self.os_user, check=True,
                              capture_output=True, text=True, **kwargs)

    def init(self) -> None:
        if (self.data_dir / "PG_VERSION").exists():
            return
        self.data_dir.mkdir(parents=True, exist_ok=True)
        pwfile = self.data_dir.parent / ".initdb-password"
        pwfile.write_text(self.password + "\n")
        if self.os_user:
            shutil.chown(self.data_dir, self.os_user)
            shutil.chown(pwfile, self.os_user)
        try:
            self._run("initdb", "-D", str(self.data_dir), "-U", DB_USER, "--auth=scram-sha-256",
                      f"--pwfile={pwfile}", "-E", "UTF8", cwd="/")
        finally:
            pwfile.unlink(missing_ok=True)

    def start(self, timeout: float = 60) -> None:
        """Initialise if needed, start in the foreground of a child process, create the database."""
        self.init()
        self.process = subprocess.Popen(
            [str(postgres_bindir() / "postgres"), "-D", str(self.data_dir), "-p", str(self.port),
             "-c", f"listen_addresses={LOOPBACK}", "-c", f"unix_socket_directories={self.data_dir}",
             "-c", f"max_connections={MAX_CONNECTIONS}"],
            user=self.os_user, cwd="/", stdout=subprocess.DEVNULL, stderr=open(self.data_dir.parent / "postgres.log", "ab"),
            start_new_session=True)
        deadline = time.monotonic() + timeout
        while True:
            ready = subprocess.run([str(postgres_bindir() / "pg_isready"), "-h", LOOPBACK, "-p", str(self.port)],
                                   capture_output=True)
            if ready.returncode == 0:
                break
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"PostgreSQL did not start; see {self.data_dir.parent / 'postgres.log'}")
            time.sleep(0.2)
        exists = self.psql("SELECT 1 FROM pg_database WHERE datname = %s" % _quote(DATABASE))
        if not exists.strip():
            self.psql(f"CREATE DATABASE {DATABASE}")

    def psql(self, sql: str, database: str = "postgres") -> str:
        env = {**os.environ, "PGPASSWORD": self.password}
        done = subprocess.run([str(postgres_bindir() / "psql"), "-h", LOOPBACK, "-p", str(self.port), "-U", DB_USER,
                               "-d", database, "-tAc", sql], env=env, capture_output=True, text=True, check=True)
        return done.stdout

    @property
    def uri(self) -> str:
        """SQLAlchemy URI without the password (the server gets it from PGPASSWORD)."""
        return f"postgresql+psycopg2://{DB_USER}@{LOOPBACK}:{self.port}/{DATABASE}"

    def stop(self, timeout: float = 30) -> None:
        """Fast shutdown (SIGINT to the postmaster's process id), then SIGKILL if it hangs."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGINT)
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()


def _quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


@dataclass
class TrackingServer:
    """`mlflow server` on a backend store, serving artifacts from `artifacts_dir`, in its own process group."""

    backend_uri: str
    artifacts_dir: Path
    port: int
    host: str = LOOPBACK
    workers: int = 2
    auth_config: Path | None = None
    """an MLflow basic-auth config file: the server runs the basic-auth app"""
    env: dict | None = None
    process: subprocess.Popen | None = None
    log: Path | None = None

    def __post_init__(self):
        if self.workers * (POOL_SIZE + MAX_OVERFLOW) > MAX_CONNECTIONS - RESERVED_CONNECTIONS:
            raise SystemExit(f"{self.workers} server workers x {POOL_SIZE + MAX_OVERFLOW} connections exceed "
                             f"PostgreSQL's {MAX_CONNECTIONS} (minus {RESERVED_CONNECTIONS} reserved)")

    @property
    def uri(self) -> str:
        return f"http://{LOOPBACK if self.host in ('0.0.0.0', '::') else self.host}:{self.port}"

    def start(self, timeout: float = 120) -> None:
        env = {**os.environ, **(self.env or {}), "MLFLOW_SQLALCHEMYSTORE_POOL_SIZE": str(POOL_SIZE),
               "MLFLOW_SQLALCHEMYSTORE_MAX_OVERFLOW": str(MAX_OVERFLOW),
               "MLFLOW_SQLALCHEMYSTORE_POOL_RECYCLE": "3600", "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
        command = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", self.backend_uri,
                   "--serve-artifacts", "--artifacts-destination", str(Path(self.artifacts_dir).resolve()),
                   "--host", self.host, "--port", str(self.port), "--workers", str(self.workers)]
        if self.auth_config is not None:
            command += ["--app-name", "basic-auth"]
            env["MLFLOW_AUTH_CONFIG_PATH"] = str(self.auth_config)
        log = open(self.log, "ab") if self.log else subprocess.DEVNULL
        self.process = subprocess.Popen(command, env=env, stdout=log, stderr=log, start_new_session=True)
        if not wait_healthy(self.uri, self.process, timeout):
            self.stop()
            raise RuntimeError(f"the MLflow server did not start{f'; see {self.log}' if self.log else ''}")

    def stop(self, timeout: float = 30) -> None:
        """SIGTERM to the server's process group (its id is the server's process id), then SIGKILL."""
        if self.process is None or self.process.poll() is not None:
            return
        os.killpg(self.process.pid, signal.SIGTERM)
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()


def wait_healthy(base_url: str, process: subprocess.Popen, timeout: float) -> bool:
    """True once `base_url`/health answers 200; False if `process` exits or `timeout` seconds pass first."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(f"{base_url}/health", timeout=2) as response:
                if response.status == 200:
                    return True
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            return False
        time.sleep(0.5)


def write_auth_config(data_dir: Path, admin: str) -> Path:
    """MLflow's basic-auth config: users in a SQLite file beside the data, READ for users by default."""
    path = Path(data_dir) / "basic_auth.ini"
    text = (f"[mlflow]\ndefault_permission = READ\ndatabase_uri = sqlite:///{(Path(data_dir) / 'basic_auth.db').resolve()}\n"
            f"admin_username = {admin}\n"
            "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(text)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m study.server", description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=Path("results/tracking-server"),
                        help="database, artifacts, logs and secrets (default: results/tracking-server)")
    parser.add_argument("--port", type=int, default=5001, help="the server's port (default 5001)")
    parser.add_argument("--db-port", type=int, default=5433, help="PostgreSQL's port on 127.0.0.1 (default 5433)")
    parser.add_argument("--host", default=LOOPBACK, help="address the server listens on (default 127.0.0.1)")
    parser.add_argument("--workers", type=int, default=2, help="server worker processes (default 2)")
    parser.add_argument("--auth", action="store_true", help="MLflow's basic-auth app (needed for another --host)")
    args = parser.parse_args(argv)
    if args.host not in (LOOPBACK, "localhost") and not args.auth:
        parser.error(f"--host {args.host} lets anyone on that network write and delete runs: add --auth")
    data_dir = args.data_dir.resolve()
    data_dir.mkdir(parents=True, exist_ok=True)
    env = {}
    auth_config = None
    if args.auth:
        user, password = os.environ.get("MLFLOW_TRACKING_USERNAME"), os.environ.get("MLFLOW_TRACKING_PASSWORD")
        if not user or not password:
            parser.error("--auth takes the admin's name and password from MLFLOW_TRACKING_USERNAME and "
                         "MLFLOW_TRACKING_PASSWORD: export both")
        auth_config = write_auth_config(data_dir, user)
        env = {"MLFLOW_AUTH_ADMIN_PASSWORD": password,
               "MLFLOW_FLASK_SERVER_SECRET_KEY": _secret(data_dir / "flask-secret")}
    stopping = False

    def stop(*_):
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)  # also when started in the background, where SIGINT is ignored
    database = Postgres(data_dir / "postgres", args.db_port)
    server = None
    try:
        database.start()
        server = TrackingServer(database.uri, data_dir / "artifacts", args.port, args.host, args.workers,
                                auth_config, env={**env, "PGPASSWORD": database.password},
                                log=data_dir / "mlflow-server.log")
        server.start()
        print(f"MLflow server on PostgreSQL: export MLFLOW_TRACKING_URI={server.uri}"
              + ("  (and MLFLOW_TRACKING_USERNAME, MLFLOW_TRACKING_PASSWORD)" if args.auth else ""), flush=True)
        print(f"data in {data_dir}; Ctrl-C stops the server and the database", flush=True)
        while not stopping and server.process.poll() is None:
            time.sleep(1)
    finally:
        if server is not None:
            server.stop()
        database.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
