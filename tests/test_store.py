"""One SQLite store, many writers: concurrent real training jobs lose nothing; the UI serves it.

The store is created once by `init-store` (as make's $(STORE) target does), then several
`python -m study train` processes write into it at the same time. Every run must end
FINISHED with every param and every metric point, and no job may see "database is locked".
The same store is then served by `make ui` (a real `mlflow server`) and queried over REST.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

import helpers
from helpers import free_port
from study import receipts, tracked_run, tracking
from study.diagnostics import STEP_FEATURES
from study.config import RunConfig, flat_params
from study.server import wait_healthy

ROOT = Path(__file__).resolve().parent.parent
PROFILE = "smoke"
EPISODES = 60
JOBS = [("nominal", 0), ("robust-l1", 1), ("robust-l2", 2), ("nominal", 3)]
PER_EPISODE = {"nominal": ["episode_return", "episode_return_scaled", "episode_length", *STEP_FEATURES,
                           "outcome_code"]}
PER_EPISODE["robust-l1"] = PER_EPISODE["robust-l2"] = PER_EPISODE["nominal"] + ["attack_delta_norm",
                                                                                "attack_iterations"]
PER_UPDATE = ["update_env_steps", "update_policy_loss", "update_value_loss", "update_approx_kl",
              "update_clip_fraction", "update_entropy", "update_policy_std_0", "update_policy_std_1",
              "update_learning_rate", "update_clip_range"]
"""logged at step = update number, once per PPO update"""
SUMMARY = ["final_mean_return", "env_steps", "train_seconds", "steps_per_second"]


def clean_env() -> dict:
    return helpers.clean_env(PYTHONUNBUFFERED="1")


@pytest.fixture(scope="module")
def concurrent_store(tmp_path_factory, job_python):
    """A fresh store made once by init-store, then len(JOBS) training processes started together."""
    results = tmp_path_factory.mktemp("store") / "results"
    started = time.perf_counter()
    init = subprocess.run([job_python, "-m", "study", "init-store", "--profile", PROFILE,
                           "--results-dir", str(results)], cwd=ROOT, env=clean_env(),
                          capture_output=True, text=True, timeout=120)
    assert init.returncode == 0, init.stderr
    procs = [subprocess.Popen([job_python, "-m", "study", "train", "--agent", kind, "--seed", str(seed),
                               "--profile", PROFILE, "--episodes", str(EPISODES), "--no-progress",
                               "--results-dir", str(results)],
                              cwd=ROOT, env=clean_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for kind, seed in JOBS]
    outputs = []
    try:
        for proc in procs:
            out, err = proc.communicate(timeout=240)
            outputs.append((proc.returncode, out, err))
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    print(f"init-store + {len(JOBS)} concurrent jobs: {time.perf_counter() - started:.1f} s")
    return results, outputs


def test_concurrent_jobs_all_finish_without_lock_errors(concurrent_store):
    results, outputs = concurrent_store
    for (kind, seed), (code, out, err) in zip(JOBS, outputs):
        assert "database is locked" not in err + out, err
        assert code == 0, f"{kind}-seed{seed} exited {code}:\n{err[-2000:]}"
        assert out.strip().splitlines()[-1].startswith(f"{kind}-seed{seed}: {EPISODES} episodes")


FINGERPRINT = ["fingerprint_policy_std_0", "fingerprint_policy_std_1", "fingerprint_v_s0_raw",
               *[f"fingerprint_adam_sqrt_v_{part}_{i}" for part in ("std_param", "mean_bias") for i in (0, 1)],
               "fingerprint_adam_sqrt_v_value_bias_0"]
"""study/fingerprint.py's metrics, logged once at the end of training"""


def test_every_run_param_and_metric_point_landed(concurrent_store):
    results, _ = concurrent_store
    store = tracking.client(results)
    experiment = store.get_experiment_by_name(tracking.experiment_name(PROFILE))
    runs = store.search_runs([experiment.experiment_id], max_results=100)
    assert sorted(r.info.run_name for r in runs) == sorted(f"{k}-seed{s}" for k, s in JOBS)
    assert len({r.info.run_id for r in runs}) == len(JOBS)
    for kind, seed in JOBS:
        name = f"{kind}-seed{seed}"
        receipt = json.loads(receipts.receipt_path(results, PROFILE, "train", name).read_text())
        run = store.get_run(receipt["run_id"])
        assert run.info.status == "FINISHED" and run.info.run_name == name
        config = RunConfig(agent=kind, seed=seed, profile=PROFILE, episodes=EPISODES)
        assert run.data.params == flat_params(config)
        assert run.data.tags[tracked_run.TAG_HASH] == receipt["config_hash"]
        assert run.data.tags[tracked_run.TAG_AGENT] == kind and run.data.tags[tracked_run.TAG_SEED] == str(seed)
        for key in PER_EPISODE[kind]:
            history = store.get_metric_history(run.info.run_id, key)
            assert sorted(m.step for m in history) == list(range(1, EPISODES + 1)), (name, key)
        for key in SUMMARY:
            assert [m.step for m in store.get_metric_history(run.info.run_id, key)] == [EPISODES], (name, key)
        assert set(run.data.metrics) == set(PER_EPISODE[kind] + SUMMARY + PER_UPDATE + FINGERPRINT)
        updates = store.get_metric_history(run.info.run_id, "update_approx_kl")
        for key in FINGERPRINT:  # once, at the last update (logged before its own statistics are)
            steps = [m.step for m in store.get_metric_history(run.info.run_id, key)]
            assert len(steps) == 1 and steps[0] >= max(m.step for m in updates), key
        assert updates and sorted(m.step for m in updates) == list(range(1, len(updates) + 1))


# --------------------------------------------------------------------------- the UI




def http_json(url: str, body: dict | None = None, timeout: float = 5.0) -> dict:
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=timeout) as response:
        return json.loads(response.read())


def test_make_ui_serves_the_store_over_rest(concurrent_store, tmp_path, job_python):
    """`make ui` starts a real `mlflow server` (--workers 1) on 127.0.0.1:PORT for RESULTS/mlflow.db."""
    results, _ = concurrent_store
    receipt_path = receipts.receipt_path(results, PROFILE, "train", "robust-l1-seed1")
    evaluated = subprocess.run([job_python, "-m", "study", "evaluate", "--profile", PROFILE, "--train-receipt",
                                str(receipt_path), "--environments", "nominal", "mas-l1", "--episodes", "2",
                                "--no-progress", "--results-dir", str(results)], cwd=ROOT, env=clean_env(),
                               capture_output=True, text=True, timeout=120)
    assert evaluated.returncode == 0, evaluated.stderr
    port = free_port()
    log = (tmp_path / "ui.log").open("w+")
    proc = subprocess.Popen(["make", "-C", str(ROOT), "--no-print-directory", "ui", f"RESULTS={results}",
                             f"PORT={port}"], env=clean_env(), stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        assert wait_healthy(base, proc, 90), f"no /health after 90 s (exit {proc.poll()}): {Path(log.name).read_text()}"

        name = urllib.parse.quote(tracking.experiment_name(PROFILE))
        experiment = http_json(f"{base}/api/2.0/mlflow/experiments/get-by-name?experiment_name={name}")["experiment"]
        found = http_json(f"{base}/api/2.0/mlflow/runs/search", {
            "experiment_ids": [experiment["experiment_id"]],
            "filter": f"tags.`{tracked_run.TAG_STAGE}` = 'train' and tags.`{tracked_run.TAG_AGENT}` = 'robust-l1'",
            "max_results": 10,
        })["runs"]
        assert len(found) == 1
        run = found[0]
        receipt = json.loads(receipts.receipt_path(results, PROFILE, "train", "robust-l1-seed1").read_text())
        assert run["info"]["run_id"] == receipt["run_id"] and run["info"]["status"] == "FINISHED"
        tags = {tag["key"]: tag["value"] for tag in run["data"]["tags"]}
        assert tags[tracked_run.TAG_SEED] == "1" and tags[tracked_run.TAG_PROFILE] == PROFILE
        assert tags[tracked_run.TAG_HASH] == receipt["config_hash"]
        everything = http_json(f"{base}/api/2.0/mlflow/runs/search", {
            "experiment_ids": [experiment["experiment_id"]], "filter": f"tags.`{tracked_run.TAG_STAGE}` = 'train'",
        })["runs"]
        assert len(everything) == len(JOBS)
        # the runs table reads as the study's tree: evaluations nest under the training run they used
        evaluations = http_json(f"{base}/api/2.0/mlflow/runs/search", {
            "experiment_ids": [experiment["experiment_id"]], "filter": f"tags.`{tracked_run.TAG_STAGE}` = 'evaluate'",
        })["runs"]
        assert len(evaluations) == 2
        for evaluation in evaluations:
            eval_tags = {tag["key"]: tag["value"] for tag in evaluation["data"]["tags"]}
            assert eval_tags["mlflow.parentRunId"] == receipt["run_id"]
            assert eval_tags[tracked_run.TAG_TRAINING_ATTACK] == "mas-l1" and eval_tags[tracked_run.TAG_TRAINING_BUDGET] == "1.0"
        experiment_tags = {tag["key"]: tag["value"] for tag in experiment.get("tags", [])}
        assert experiment_tags["mlflow.experimentKind"] == "custom_model_development"
        output = Path(log.name).read_text()
        assert f"http://127.0.0.1:{port}" in output and str(results) in output
        assert f"http://127.0.0.1:{port}/#/experiments/{experiment['experiment_id']}/runs" in output
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=15)
        except ProcessLookupError:
            pass
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()


def test_init_store_started_side_by_side_on_a_fresh_store_all_succeed(tmp_path, job_python):
    """Two `make` calls on one fresh results folder each create the store: MLflow's migrations raced
    ("table _alembic_tmp_experiments already exists") until ensure_experiment took a file lock."""
    results = tmp_path / "results"
    procs = [subprocess.Popen([job_python, "-m", "study", "init-store", "--profile", PROFILE,
                               "--results-dir", str(results)], cwd=ROOT, env=clean_env(),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(6)]
    try:
        outputs = [proc.communicate(timeout=120) for proc in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert [proc.returncode for proc in procs] == [0] * len(procs), [err for _, err in outputs]
    ids = {out.strip().rsplit("experiment ", 1)[1].split()[0] for out, _ in outputs}
    assert len(ids) == 1, outputs
    assert tracking.require_experiment(PROFILE, results) in ids


def test_make_ui_without_a_store_says_how_to_make_one(tmp_path):
    done = subprocess.run(["make", "-C", str(ROOT), "--no-print-directory", "ui", f"RESULTS={tmp_path / 'none'}"],
                          env=clean_env(), capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "no store at" in done.stderr and "make train PROFILE=smoke" in done.stderr
    assert not (tmp_path / "none").exists()


def test_processes_of_the_study_send_no_mlflow_telemetry():
    """MLflow 3 phones home from every process unless told not to; the study's processes say no.
    The check runs outside pytest's and CI's variables, which MLflow itself reads as "testing"."""
    ci_markers = {"PYTEST_CURRENT_TEST", "GITHUB_ACTIONS", "CI", "CIRCLECI", "GITLAB_CI", "JENKINS_URL", "TRAVIS",
                  "TF_BUILD", "BITBUCKET_BUILD_NUMBER", "CODEBUILD_BUILD_ARN", "BUILDKITE", "TEAMCITY_VERSION",
                  "CLOUD_RUN_EXECUTION", "RUNBOT_HOST_URL", "RUNBOT_BUILD_NAME", "RUNBOT_WORKER_ID",
                  "MLFLOW_DISABLE_TELEMETRY", "DO_NOT_TRACK"}
    env = {k: v for k, v in helpers.clean_env().items() if k not in ci_markers}
    probe = "import {}; from mlflow.telemetry.utils import is_telemetry_disabled as off; print(off())"
    root = Path(__file__).resolve().parent.parent
    answers = [subprocess.run([sys.executable, "-c", probe.format(module)], env=env, cwd=root, capture_output=True,
                              text=True, check=True).stdout.strip() for module in ("os", "study.tracking")]
    assert answers == ["False", "True"]  # on by default in MLflow; off once the study is imported
    # what make starts (jobs, `make ui`, the tracking server) has it in its environment
    shown = subprocess.run(["make", "-s", "--no-print-directory", "-C", str(root), "--eval",
                            "show-telemetry: ; @echo $$MLFLOW_DISABLE_TELEMETRY", "show-telemetry"],
                           env=env, capture_output=True, text=True, check=True).stdout.strip()
    assert shown == "true"
