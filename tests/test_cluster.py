"""The study beyond one machine, with real parts on loopback: PostgreSQL (Debian's package, run as
the postgres user in a temporary data directory), a real `mlflow server` on it, a real Ray head with
2 CPUs and no dashboard. Everything a test starts is stopped by its process id, also on failure.

The smoke study through Ray into the server gives the local run's tables byte for byte; a Ray
worker killed mid-training is retried and every cell keeps exactly one FINISHED run; the driver
killed and rerun redoes only the missing jobs; 8 concurrent writers lose nothing; a server with
basic-auth refuses an unauthenticated write; make's jobs and the plan's are the same commands.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import secrets
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from helpers import clean_env, free_port
from study import plan, tracked_run, tracking
from study.server import TrackingServer, write_auth_config

pytest.importorskip("ray", reason="the cluster extra: pip install -e '.[cluster]' (make test installs it)")

ROOT = Path(__file__).resolve().parent.parent
TABLES = ["summary.csv", "summary.md", "summary.tex", "tests.csv", "convergence.csv", "findings.md"]


def shared_tmp() -> Path:
    """A temporary folder the postgres user can enter (pytest's tmp_path is root's alone)."""
    path = Path(tempfile.mkdtemp(prefix="study-cluster-"))
    path.chmod(0o755)
    return path


class ServerProgram:
    """`python -m study.server` (what `make tracking-server` runs) as a process of the tests."""

    def __init__(self, folder: Path, log: Path):
        self.folder, self.log = folder, log
        self.port, db_port = free_port(), free_port()
        self.uri = f"http://127.0.0.1:{self.port}"
        command = [sys.executable, "-m", "study.server", "--data-dir", str(folder / "ts"), "--port", str(self.port),
                   "--db-port", str(db_port)]
        self.process = subprocess.Popen(command, cwd=ROOT, env=clean_env(), stdout=open(log, "w"),
                                        stderr=subprocess.STDOUT, start_new_session=True)
        self.database_pid: int | None = None

    def wait_until_serving(self, timeout: float = 120) -> None:
        deadline = time.monotonic() + timeout
        while "export MLFLOW_TRACKING_URI=" not in self.log.read_text():
            assert self.process.poll() is None and time.monotonic() < deadline, self.log.read_text()
            time.sleep(0.5)
        self.database_pid = int((self.folder / "ts" / "postgres" / "postmaster.pid").read_text().split()[0])

    def kill(self) -> None:
        """Whatever is still running, by process id: the program's group and the database."""
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()
        if self.database_pid is not None:
            try:
                os.kill(self.database_pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.fixture(scope="module")
def server():
    """PostgreSQL and an MLflow server on it, started the way a user starts them; the module's last
    test stops them with SIGINT and checks that nothing is left."""
    folder = shared_tmp()
    program = ServerProgram(folder, folder / "server-program.log")
    try:
        program.wait_until_serving()
        yield program
    finally:
        program.kill()
        subprocess.run(["rm", "-rf", str(folder)], check=False)


def _start_ray_head(folder: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    head = subprocess.Popen(
        [str(Path(sys.executable).parent / "ray"), "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
         "--port", str(port), "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats",
         "--temp-dir", str(folder / "ray")],
        stdout=open(folder / "ray-head.log", "ab"), stderr=subprocess.STDOUT, start_new_session=True,
        env=clean_env(RAY_ENABLE_UV_RUN_RUNTIME_ENV="0"))
    address = f"127.0.0.1:{port}"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and head.poll() is None:
        done = subprocess.run([str(Path(sys.executable).parent / "ray"), "status", "--address", address],
                              capture_output=True, text=True, env=clean_env())
        if done.returncode == 0 and "CPU" in done.stdout:
            return head, address
        time.sleep(1)
    _stop(head)
    raise TimeoutError(f"the Ray head did not start; see {folder / 'ray-head.log'}")


def _stop(process: subprocess.Popen) -> None:
    """SIGTERM to the process (ray start --block then stops what it started), SIGKILL to its group if it hangs."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()


@pytest.fixture(scope="module")
def ray_head():
    """A Ray head on 127.0.0.1 with a token of its own: Ray 2.61 starts a head only with token
    authentication, and the token (RAY_AUTH_TOKEN_PATH) reaches every process the tests start."""
    folder = Path(tempfile.mkdtemp(prefix="study-ray-"))
    token = folder / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    patch = pytest.MonkeyPatch()
    patch.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    try:
        head, address = _start_ray_head(folder)
    except TimeoutError:  # Ray's start on a 2-core machine times out now and then: once more
        try:
            head, address = _start_ray_head(folder)
        except TimeoutError as error:
            patch.undo()
            pytest.fail(f"{error} (started twice: Ray's start on a small machine times out now and then)")
    try:
        yield address
    finally:
        _stop(head)
        patch.undo()
        subprocess.run(["rm", "-rf", str(folder)], check=False)


def make(*args: str, env: dict, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-C", str(ROOT), "--no-print-directory", *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def finished_training_runs(results: Path, profile: str = "smoke") -> dict[str, int]:
    """FINISHED training runs per run name."""
    counts: dict[str, int] = {}
    for run in tracking.finished_runs(profile, "train", results):
        counts[run.info.run_name] = counts.get(run.info.run_name, 0) + 1
    return counts


# --------------------------------------------------------------------------- the plan is make's


def commands_of_make(*args: str) -> set[tuple[str, ...]]:
    """`python -m study ...` commands that `make -n` would run, without --results-dir and the log redirection."""
    done = subprocess.run(["make", "-C", str(ROOT), "-n", "--no-print-directory", *args], env=clean_env(),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    commands = set()
    for line in done.stdout.replace("\\\n", " ").splitlines():
        if " -m study train " not in line and " -m study evaluate " not in line:
            continue
        words = shlex.split(line.split(">")[0])
        words = words[words.index("study") + 1:]
        index = words.index("--results-dir")
        commands.add(tuple(words[:index] + words[index + 2:]))
    return commands


@pytest.mark.parametrize("target, goal", [("evaluate", "evaluate"), ("sweep", "sweep-jobs"), ("ablation", "ablation-jobs")])
def test_the_ray_executor_runs_the_commands_make_runs(tmp_path, target, goal):
    results = tmp_path / "r"
    eval_flags = "--attack.budget 0.7"
    if target == "sweep":  # the sweep's jobs wait for trained agents: pretend they exist
        for job in plan.study_jobs("smoke", results, stages=("train",)):
            job.receipt.parent.mkdir(parents=True, exist_ok=True)
            job.receipt.write_text("{}")
    make_commands = commands_of_make(goal, "PROFILE=smoke", "ABLATION_SIZE=smoke", f"RESULTS={results}",
                                     "TRAIN_FLAGS=--ppo.gamma 0.98", f"EVAL_FLAGS={eval_flags}")
    jobs = plan.plan(target, "smoke", results, size="smoke", train_flags="--ppo.gamma 0.98",
                     eval_flags=eval_flags)
    assert make_commands == {job.argv for job in jobs}
    sweep_argvs = [job.argv for job in jobs if job.stage == "sweep"]
    # the sweep's own budget comes after the user's flags, so it is the one that counts
    assert all(argv.index("0.7") < argv.index("--attack.budget", argv.index("0.7")) for argv in sweep_argvs)
    # the sweep: 3 evaluations (its points at budgets 0 and 1) and 3 agents x 6 budgets; smoke: 8 ablation agents
    assert len(jobs) == {"evaluate": 2 * 3, "sweep": 3 + 3 * 6, "ablation": 2 * 8}[target]


def test_the_driver_hands_workers_run_ids_not_receipt_paths(tmp_path):
    from study.cluster import priority, worker_argv

    jobs = plan.ablation_jobs(tmp_path, "smoke")
    for job in jobs:
        if job.needs is not None:
            job.needs.parent.mkdir(parents=True, exist_ok=True)
            job.needs.write_text(json.dumps({"run_id": f"run-of-{job.needs.stem}", "run_name": job.needs.stem,
                                             "stage": "train", "profile": "ablation"}))
    finetune = next(j for j in jobs if j.name == "authors-head-finetune/robust-l1-seed0" and j.stage == "train")
    argv = worker_argv(finetune, tmp_path)
    assert "--init-from-receipt" not in argv and argv[argv.index("--init-from") + 1] == "run-of-nominal-seed0"
    evaluation = next(j for j in jobs if j.stage == "evaluate")
    assert worker_argv(evaluation, tmp_path)[3:5] == ["--run-id", f"run-of-{evaluation.needs.stem}"]
    ordered = sorted(plan.study_jobs("paper", tmp_path), key=priority)
    assert ordered[0].stage == "evaluate" and ordered[-1].kind == "nominal" and ordered[-1].stage == "train"


def test_the_driver_refuses_jobs_that_could_never_run_before_starting_anything(tmp_path, capsys):
    from study import cluster

    assert cluster.run(plan.sweep_jobs("smoke", tmp_path / "r"), tmp_path / "r") == 2  # nothing trained yet
    assert "train first" in capsys.readouterr().out
    assert cluster.main(["evaluate", "--profile", "papr", "--results-dir", str(tmp_path / "r")]) == 2
    assert "unknown profile 'papr'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


# --------------------------------------------------------------------------- real cluster parts


def test_smoke_study_through_ray_into_the_postgres_server_matches_a_local_run(tmp_path, ray_head, server, job_python):
    local = subprocess.Popen(["make", "-C", str(ROOT), "--no-print-directory", "reproduce", "PROFILE=smoke",
                              f"RESULTS={tmp_path / 'local'}", f"FIGURES={tmp_path / 'lf'}", f"PY={job_python}"], env=clean_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:  # side by side: the local run on make's cores, the other through Ray into the server
        on_ray = make("reproduce", "EXECUTOR=ray", "PROFILE=smoke", f"RESULTS={tmp_path / 'ray'}",
                      f"FIGURES={tmp_path / 'rf'}", f"PY={job_python}", env=clean_env(RAY_ADDRESS=ray_head, MLFLOW_TRACKING_URI=server.uri))
        local_output = local.communicate(timeout=600)[0]
    finally:
        if local.poll() is None:
            local.kill()
            local.wait()
    assert local.returncode == 0, local_output
    assert on_ray.returncode == 0, on_ray.stdout + on_ray.stderr
    assert "jobs on 2 CPUs of 1 node(s)" in on_ray.stdout
    assert not (tmp_path / "ray" / "mlflow.db").exists()  # every run went to the server
    for name in TABLES:
        assert (tmp_path / "ray" / "smoke" / name).read_bytes() == (tmp_path / "local" / "smoke" / name).read_bytes(), name
    # the receipts and logs are the driver's, on this machine
    receipts = sorted(p.name for p in (tmp_path / "ray" / "smoke" / "receipts" / "evaluate").glob("*.json"))
    assert receipts == sorted(f"{job.name}.json" for job in plan.study_jobs("smoke", tmp_path, stages=("train",)))
    assert (tmp_path / "ray" / "smoke" / "logs" / "train-nominal-seed0.log").read_text().strip()


def ray_worker_pids() -> list[int]:
    """Ray worker processes executing a job (Ray titles them ray::run_job)."""
    import psutil

    found = []
    for process in psutil.process_iter(["cmdline"]):
        if (process.info["cmdline"] or [""])[0].startswith("ray::run_job"):
            found.append(process.pid)
    return found


def test_a_killed_worker_is_retried_and_a_killed_driver_reruns_only_missing_jobs(tmp_path, ray_head):
    results = tmp_path / "r"
    # longer than smoke training (40 episodes take a second on a warm worker): time to kill one
    # mid-run; the fast recipe keeps the whole test short
    command = [sys.executable, "-m", "study.cluster", "evaluate", "--profile", "smoke", "--results-dir", str(results),
               "--train-flags", "--recipe ours --episodes 400"]
    env = clean_env(RAY_ADDRESS=ray_head)
    log = open(tmp_path / "driver.log", "w")
    driver = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True)
    try:
        # 1. a worker killed while its training run is RUNNING in the store
        deadline = time.monotonic() + 300
        killed = None
        # the store is the driver's to create: reading it earlier would race its migrations
        while time.monotonic() < deadline and "ray: " not in (tmp_path / "driver.log").read_text():
            time.sleep(0.5)
        while time.monotonic() < deadline and killed is None and driver.poll() is None:
            time.sleep(0.5)
            running = tracking.client(results).search_runs(
                [tracking.require_experiment("smoke", results)], "attributes.status = 'RUNNING'")
            pids = ray_worker_pids()
            if running and pids:
                os.kill(pids[0], signal.SIGKILL)
                killed = pids[0]
        assert killed is not None, (tmp_path / "driver.log").read_text()
        # 2. the driver killed once a training receipt exists
        train_receipts = [job.receipt for job in plan.study_jobs("smoke", results, stages=("train",))]
        while time.monotonic() < deadline and not any(r.exists() for r in train_receipts):
            time.sleep(0.5)
        os.killpg(driver.pid, signal.SIGKILL)
        driver.wait()
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.wait()
    before = {p: p.read_bytes() for p in (results / "smoke" / "receipts").rglob("*.json")}
    assert before
    rerun = subprocess.run(command, env=env, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    all_jobs = plan.study_jobs("smoke", results)
    assert all(job.receipt.exists() for job in all_jobs)
    assert {p: p.read_bytes() for p in before} == before  # finished jobs were not redone
    assert f"ray: {len(all_jobs) - len(before)} jobs" in rerun.stdout
    assert finished_training_runs(results) == {f"{kind}-seed0": 1 for kind in ("nominal", "robust-l1", "robust-l2")}
    statuses = [r.info.status for r in tracking.client(results).search_runs(
        [tracking.require_experiment("smoke", results)], f"tags.`{tracked_run.TAG_STAGE}` = 'train'")]
    assert statuses.count("FINISHED") == 3 and len(statuses) > 3  # the killed attempts stay unfinished


def _write_runs(uri: str, experiment_id: str, writer: int, runs: int, points: int) -> None:
    from mlflow.entities import Metric, Param
    from mlflow.tracking import MlflowClient

    store = MlflowClient(uri)
    for r in range(runs):
        run = store.create_run(experiment_id, run_name=f"w{writer}-r{r}")
        store.log_batch(run.info.run_id, params=[Param(f"p{i}", str(i)) for i in range(20)])
        for start in range(0, points, 100):
            store.log_batch(run.info.run_id, metrics=[Metric("m", float(s), 0, s) for s in range(start, start + 100)])
        store.set_terminated(run.info.run_id, "FINISHED")


def test_eight_concurrent_writers_into_the_postgres_store_lose_nothing(server):
    from mlflow.tracking import MlflowClient

    store = MlflowClient(server.uri)
    experiment_id = store.create_experiment(f"writers-{time.time_ns()}")
    context = multiprocessing.get_context("spawn")
    writers = [context.Process(target=_write_runs, args=(server.uri, experiment_id, w, 2, 300)) for w in range(8)]
    for w in writers:
        w.start()
    for w in writers:
        w.join(300)
    assert [w.exitcode for w in writers] == [0] * 8
    runs = store.search_runs([experiment_id], max_results=1000)
    assert len(runs) == 16 and all(r.info.status == "FINISHED" for r in runs)
    assert all(len(r.data.params) == 20 for r in runs)
    for run in runs:
        history = store.get_metric_history(run.info.run_id, "m")
        assert sorted(m.step for m in history) == list(range(300))


def test_a_server_with_basic_auth_refuses_an_unauthenticated_write(tmp_path):
    config = write_auth_config(tmp_path, "admin")
    srv = TrackingServer(f"sqlite:///{tmp_path / 'store.db'}", tmp_path / "artifacts", free_port(), auth_config=config,
                         env={"MLFLOW_AUTH_ADMIN_PASSWORD": "a-test-password-1",
                              "MLFLOW_FLASK_SERVER_SECRET_KEY": "test-secret"}, log=tmp_path / "server.log")
    try:
        srv.start()
        body = json.dumps({"name": "anyone"}).encode()
        request = urllib.request.Request(f"{srv.uri}/api/2.0/mlflow/experiments/create", data=body,
                                         headers={"Content-Type": "application/json"}, method="POST")
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(request, timeout=10)
        assert refused.value.code == 401
        import base64

        request.add_header("Authorization", "Basic " + base64.b64encode(b"admin:a-test-password-1").decode())
        with urllib.request.urlopen(request, timeout=10) as response:
            assert response.status == 200 and "experiment_id" in json.loads(response.read())
    finally:
        srv.stop()


def test_the_server_refuses_another_host_without_auth():
    done = subprocess.run([sys.executable, "-m", "study.server", "--host", "0.0.0.0"], capture_output=True, text=True,
                          cwd=ROOT, env=clean_env(), timeout=60)
    assert done.returncode == 2 and "add --auth" in done.stderr


def test_make_tracking_servers_program_serves_runs_and_stops_everything_it_started(server):
    """The module's server (`python -m study.server`, what `make tracking-server` runs): a run written
    over HTTP, then SIGINT stops the server and the database's process. Last in the module: the
    tests above share this server."""
    from mlflow.tracking import MlflowClient

    assert f"export MLFLOW_TRACKING_URI={server.uri}" in server.log.read_text()
    store = MlflowClient(server.uri)
    run = store.create_run(store.create_experiment("through-make-tracking-server"))
    store.log_metric(run.info.run_id, "m", 1.0)
    assert store.get_run(run.info.run_id).data.metrics == {"m": 1.0}
    server.process.send_signal(signal.SIGINT)
    assert server.process.wait(60) == 0
    with pytest.raises(ProcessLookupError):
        os.kill(server.database_pid, 0)
    with pytest.raises(OSError):  # nothing serves the port any more
        socket.create_connection(("127.0.0.1", server.port), timeout=2).close()
