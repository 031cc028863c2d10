"""The Makefile as a DAG of real files, driven through real `make` runs on the smoke profile.

One scenario (module fixture) walks a fresh results folder through a user's life: a bad job
fails under -j2 and stops make; one target trains; a second run is SIGKILLed mid-training;
the next `make train` redoes exactly the killed jobs; a third does nothing; `make reproduce`
evaluates and analyses without counting the killed runs, and a second `make reproduce` runs
nothing. The other tests only parse the Makefile.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from helpers import clean_env
from study import tracked_run, tracking
from study.config import AGENT_KINDS, PROFILES

ROOT = Path(__file__).resolve().parent.parent
PROFILE = "smoke"
RUNS = [f"{kind}-seed{seed}" for kind in AGENT_KINDS for seed in PROFILES[PROFILE].seeds]
KILLED = [run for run in RUNS if not run.startswith("nominal")]
PARALLEL = min(len(os.sched_getaffinity(0)), len(KILLED))  # jobs make runs side by side by default
TABLES = ["summary.csv", "summary.md", "summary.tex", "tests.csv", "convergence.csv"]
FIGURES = [f"{name}.{fmt}" for name in ("convergence", "histograms-l1", "histograms-l2", "controls")
           for fmt in ("png", "pdf")]




def make(*args: str, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-C", str(ROOT), "--no-print-directory", *args], env=env or clean_env(),
                          capture_output=True, text=True, timeout=timeout)


def make_var(expression: str, *args: str, env: dict | None = None) -> str:
    """The value of a make expression, as the Makefile defines it (nothing else runs)."""
    done = make("-s", f"--eval=print-it: ; @: $(info {expression})", "print-it", *args, env=env)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


# --------------------------------------------------------------------------- parsing only


def test_help_lists_every_target_on_one_line():
    done = make("help")
    assert done.returncode == 0, done.stderr
    lines = {line.split()[0]: line for line in done.stdout.splitlines() if line.startswith("  ") and line.split()}
    for target in ("reproduce", "train", "train-nominal", "train-robust-l1", "train-robust-l2", "evaluate",
                   "snapshot", "table", "figures", "analysis", "ui", "help"):
        assert target in lines and len(lines[target].split()) > 1, target
    assert "TRAIN_FLAGS" in done.stdout and "PORT" in done.stdout
    assert make().stdout == done.stdout  # `make` alone is help


@pytest.mark.parametrize("goal", ["reproduce", "train", "train-nominal", "evaluate", "table"])
def test_unknown_profile_stops_before_any_job(tmp_path, goal):
    done = make(goal, "PROFILE=papr", f"RESULTS={tmp_path / 'r'}", f"FIGURES={tmp_path / 'f'}")
    assert done.returncode != 0
    assert "unknown PROFILE 'papr'; known: paper quick smoke" in done.stderr
    assert not (tmp_path / "r").exists() and not (tmp_path / "f").exists()


def test_every_profile_parses_without_a_rule_defined_twice():
    # the experiments' pages live in results/<experiment>/ and a study profile's in results/<profile>/:
    # PROFILE=faithful or released (export, import, status) must not define both rules for one file
    profiles = make_var("$(EXPORT_PROFILES)").split()
    assert {"paper", "faithful", "released"} <= set(profiles)
    for profile in profiles:
        done = make("-n", "status", f"PROFILE={profile}")
        assert done.returncode == 0, done.stderr
        assert "warning" not in done.stderr, (profile, done.stderr[:500])


def test_jobs_default_to_every_core_and_a_users_j_wins():
    cores = len(os.sched_getaffinity(0))

    def jobs(*args, env=None):  # MAKEFLAGS also holds the --eval text: keep the -jN words only
        return [word for word in make_var("$(MAKEFLAGS)", *args, env=env).split() if re.fullmatch(r"-j\d*", word)]

    assert jobs() == [f"-j{cores}"]
    assert jobs("-j1") == ["-j1"]
    assert jobs("-j3") == ["-j3"]
    assert jobs(env={**clean_env(), "MAKEFLAGS": "-j1"}) == ["-j1"]


def test_every_job_waits_for_the_store_order_only(tmp_path):
    """`make -p` database: each receipt rule has $(STORE) after the '|' (order-only), none before it."""
    results = tmp_path / "r"
    done = make("-p", "-n", "PROFILE=paper", f"RESULTS={results}", "evaluate")  # -n: print, run no job
    assert done.returncode == 0, done.stderr
    rules = re.findall(rf"^({results}/paper/receipts/(?:train|evaluate)/[^:%\n]+\.json): ?([^\n]*)$",
                       done.stdout, flags=re.M)
    targets = {target for target, _ in rules}
    assert len(targets) == 2 * 3 * 7, targets
    for target, prerequisites in rules:
        normal, _, order_only = prerequisites.partition("|")
        assert f"{results}/paper/store.json" in order_only.split(), (target, prerequisites)
        assert "store.json" not in normal, (target, prerequisites)



@pytest.mark.parametrize("receipt, job", [
    ("paper/receipts/evaluate/robust-l1-seed3.json", "evaluate --profile paper --train-receipt"),
    ("paper/receipts/sweep/nominal-seed5/b1.5.json", "--attack.budget 1.5 --environments mas-l1"),
    ("released/receipts/evaluate/fitted-paper-length/nominal-seed1.json", "--variant fitted-paper-length"),
])
def test_one_job_is_redone_by_naming_its_receipt(tmp_path, receipt, job):
    """A receipt is a goal of its own: make knows its rule without a phony target beside it."""
    results = tmp_path / "r"
    done = make("-n", f"RESULTS={results}", f"{results}/{receipt}")
    assert done.returncode == 0, done.stderr
    assert job in done.stdout
    assert not results.exists() or not list(results.rglob("*.json"))  # -n: nothing ran

def test_rebuilding_everything_never_reinstalls_the_venv(tmp_path):
    """`make -B` remakes every target; the venv is made on first use only (and by `make install`)."""
    done = make("-n", "-B", "reproduce", "PROFILE=smoke", f"RESULTS={tmp_path / 'r'}", f"FIGURES={tmp_path / 'f'}")
    assert done.returncode == 0, done.stderr
    assert "pip install" not in done.stdout and "-m study train" in done.stdout
    assert not (tmp_path / "r").exists()


# --------------------------------------------------------------------------- the scenario


def training_runs(results: Path) -> dict[str, object]:
    store = tracking.client(results)
    experiment = store.get_experiment_by_name(tracking.experiment_name(PROFILE))
    if experiment is None:
        return {}
    runs = store.search_runs([experiment.experiment_id], f"tags.`{tracked_run.TAG_STAGE}` = 'train'", max_results=1000)
    return {run.info.run_id: run for run in runs}


def all_runs(results: Path) -> set[str]:
    store = tracking.client(results)
    experiment = store.get_experiment_by_name(tracking.experiment_name(PROFILE))
    return {run.info.run_id for run in store.search_runs([experiment.experiment_id], max_results=1000)}


def processes_mentioning(text: str) -> list[str]:
    """Command lines of live processes that mention `text` or hold a file under it open (the jobs of
    one results folder: a job forked by the suite's warm interpreter has the server's command line,
    but its log as stdout)."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = next(line for line in (proc / "status").read_text().splitlines() if line.startswith("State:"))
            files = [os.readlink(fd) for fd in (proc / "fd").iterdir()] if proc.name.isdigit() else []
        except (OSError, StopIteration, UnicodeDecodeError):
            continue
        if (text in cmdline or any(f.startswith(text) for f in files)) and "zombie" not in state:
            found.append(cmdline)
    return found


def mtimes(paths) -> dict[Path, int]:
    return {Path(p): Path(p).stat().st_mtime_ns for p in paths if Path(p).exists()}


@pytest.fixture(scope="module")
def scenario(tmp_path_factory, job_python):
    base = tmp_path_factory.mktemp("make")
    results, figures = base / "results", base / "figures"
    r = results / PROFILE
    train_receipts = {run: r / "receipts" / "train" / f"{run}.json" for run in RUNS}
    eval_receipts = {run: r / "receipts" / "evaluate" / f"{run}.json" for run in RUNS}
    where = [f"PROFILE={PROFILE}", f"RESULTS={results}", f"FIGURES={figures}", f"PY={job_python}"]
    s: dict = {"results": results, "figures": figures, "train_receipts": train_receipts,
               "eval_receipts": eval_receipts, "seconds": {}}

    def timed(step, *args, **kwargs):
        start = time.perf_counter()
        done = make(*args, *where, **kwargs)
        s["seconds"][step] = time.perf_counter() - start
        s[step] = done
        return done

    # 1. Every job fails (a bad flag) under the default -j: make stops non-zero, shows the log's tail.
    timed("failing", "train", "TRAIN_FLAGS=--ppo.gamma 1.5")
    s["after_failing"] = {"receipts": mtimes(train_receipts.values()), "runs": training_runs(results)}

    # 2. One target trains normally.
    timed("nominal", "train-nominal")
    s["nominal_mtime"] = mtimes([train_receipts["nominal-seed0"]])

    # 3. The other jobs run until metrics land, then the whole make process group gets SIGKILL.
    start = time.perf_counter()
    log = base / "killed-make.log"
    with log.open("w") as out:
        proc = subprocess.Popen(["make", "-C", str(ROOT), "--no-print-directory", "train", *where,
                                 "TRAIN_FLAGS=--episodes 100000"], env=clean_env(), stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
    running = {}
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:
            running = {run_id: run for run_id, run in training_runs(results).items()
                       if run.info.status == "RUNNING"}
            if len(running) == PARALLEL and any(run.data.metrics for run in running.values()):
                break
            time.sleep(0.5)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # make, its shells and the python jobs: one group
        except ProcessLookupError:
            pass
        proc.wait()
    s["seconds"]["killed"] = time.perf_counter() - start
    s["killed_log"] = log.read_text()
    deadline = time.monotonic() + 10  # SIGKILLed processes take a moment to exit
    while (survivors := processes_mentioning(str(results))) and time.monotonic() < deadline:
        time.sleep(0.2)
    s["survivors"] = survivors
    s["running_at_kill"] = running
    s["after_kill"] = {"receipts": mtimes(train_receipts.values()), "runs": training_runs(results)}

    # 4. The next make redoes the killed jobs; 5. the one after does nothing.
    timed("resumed", "train")
    s["after_resume"] = {"receipts": mtimes(train_receipts.values()), "runs": training_runs(results)}
    timed("third", "train")
    s["after_third"] = {"runs": training_runs(results)}

    # 6. The whole study from there, twice.
    timed("reproduce", "reproduce")
    outputs = [r / name for name in TABLES] + [figures / PROFILE / name for name in FIGURES]
    outputs += [r / "train_episodes.parquet", r / "eval_episodes.parquet"]
    s["outputs"] = outputs
    everything = [*train_receipts.values(), *eval_receipts.values(), *outputs]
    s["after_reproduce"] = {"mtimes": mtimes(everything), "runs": all_runs(results)}
    timed("reproduce_again", "reproduce")
    s["after_reproduce_again"] = {"mtimes": mtimes(everything), "runs": all_runs(results)}

    # 7. A fresh clone: the committed snapshot, no store, no receipts; `make table figures` remakes the rest.
    clone_results, clone_figures = base / "clone" / "results", base / "clone" / "figures"
    for name in ("train_episodes.parquet", "eval_episodes.parquet"):
        (clone_results / PROFILE).mkdir(parents=True, exist_ok=True)
        (clone_results / PROFILE / name).write_bytes((r / name).read_bytes())
    s["clone"] = make("table", "figures", f"PROFILE={PROFILE}", f"RESULTS={clone_results}", f"FIGURES={clone_figures}",
                      f"PY={job_python}")
    s["clone_outputs"] = {path: ((clone_results if path.is_relative_to(results) else clone_figures)
                                 / path.relative_to(results if path.is_relative_to(results) else figures))
                          for path in outputs}
    print({step: round(sec, 1) for step, sec in s["seconds"].items()})
    return s


def test_a_failing_job_shows_its_log_and_stops_make(scenario):
    done = scenario["failing"]
    assert done.returncode != 0
    assert "FAILED train" in done.stdout and "ppo.gamma" in done.stdout  # the tail of the job's log
    assert "logs/train-" in done.stdout
    assert scenario["after_failing"]["receipts"] == {}
    assert scenario["after_failing"]["runs"] == {}  # bad input never reaches the store
    assert (scenario["results"] / PROFILE / "store.json").exists()  # the store was made once, first


def test_each_job_prints_a_one_line_summary(scenario):
    out = scenario["nominal"].stdout
    assert scenario["nominal"].returncode == 0, scenario["nominal"].stderr
    episodes = PROFILES[PROFILE].train_episodes
    assert re.search(rf"^nominal-seed0: {episodes} episodes, .* steps .* run [0-9a-f]{{32}}$", out, flags=re.M), out
    assert not re.search(r"^(train )?robust-l\d-seed", out, flags=re.M), out  # train-nominal ran no robust job
    reproduce = scenario["reproduce"].stdout
    for run in RUNS:
        assert re.search(rf"^eval {run}: nominal -?\d", reproduce, flags=re.M), reproduce


def test_sigkill_leaves_the_run_running_and_no_receipt(scenario):
    running = scenario["running_at_kill"]
    names = sorted(run.info.run_name for run in running.values())
    assert len(names) == PARALLEL and set(names) <= set(KILLED), scenario["killed_log"]
    assert any(run.data.metrics for run in running.values())  # killed half way, after metrics landed
    assert scenario["survivors"] == []  # SIGKILL of the process group took every job with it
    after = scenario["after_kill"]
    assert list(after["receipts"]) == [scenario["train_receipts"]["nominal-seed0"]]
    for run_id in running:
        assert after["runs"][run_id].info.status == "RUNNING"
    assert scenario["after_kill"]["receipts"] == {**scenario["nominal_mtime"]}


def test_the_next_make_redoes_exactly_the_killed_jobs(scenario):
    done = scenario["resumed"]
    assert done.returncode == 0, done.stdout + done.stderr
    before, after = scenario["after_kill"], scenario["after_resume"]
    new = {run_id: run for run_id, run in after["runs"].items() if run_id not in before["runs"]}
    assert sorted(run.info.run_name for run in new.values()) == sorted(KILLED)
    assert all(run.info.status == "FINISHED" for run in new.values())
    assert "train nominal" not in done.stdout
    receipts = scenario["train_receipts"]
    assert after["receipts"][receipts["nominal-seed0"]] == before["receipts"][receipts["nominal-seed0"]]
    for run in KILLED:
        receipt = json.loads(receipts[run].read_text())
        assert receipt["run_id"] in new and receipt["episodes"] == PROFILES[PROFILE].train_episodes
    for run_id in scenario["running_at_kill"]:
        assert after["runs"][run_id].info.status == "RUNNING"  # the killed run stays as it was


def test_a_third_make_does_nothing(scenario):
    done = scenario["third"]
    assert done.returncode == 0 and "Nothing to be done for 'train'" in done.stdout, done.stdout
    assert set(scenario["after_third"]["runs"]) == set(scenario["after_resume"]["runs"])


def test_reproduce_evaluates_and_analyses_without_the_killed_runs(scenario):
    done = scenario["reproduce"]
    assert done.returncode == 0, done.stdout + done.stderr
    assert "train " not in done.stdout  # every training receipt was there
    assert all(path.exists() for path in scenario["outputs"])
    results = scenario["results"]
    train = pd.read_parquet(results / PROFILE / "train_episodes.parquet")
    receipts = {run: json.loads(path.read_text())["run_id"] for run, path in scenario["train_receipts"].items()}
    assert set(train["run_id"]) == set(receipts.values())
    assert not set(train["run_id"]) & set(scenario["running_at_kill"])
    evaluated = pd.read_parquet(results / PROFILE / "eval_episodes.parquet")
    assert set(evaluated["training_run_id"]) == set(receipts.values())


def test_a_fresh_clone_reruns_the_analysis_from_the_committed_snapshot_byte_for_byte(scenario):
    done = scenario["clone"]
    assert done.returncode == 0, done.stdout + done.stderr
    assert "analysis table" in done.stdout and "analysis figures" in done.stdout
    for original, copy in scenario["clone_outputs"].items():
        assert copy.read_bytes() == original.read_bytes(), copy.name
    clone = next(iter(scenario["clone_outputs"].values())).parents[1]
    assert not (clone / "mlflow.db").exists()  # no store was needed, none was made


def test_a_second_reproduce_runs_nothing(scenario):
    done = scenario["reproduce_again"]
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip().splitlines() == [line for line in done.stdout.strip().splitlines()
                                                if line.startswith("done:")]
    first, second = scenario["after_reproduce"], scenario["after_reproduce_again"]
    assert second["runs"] == first["runs"]
    assert second["mtimes"] == first["mtimes"] and len(first["mtimes"]) == 2 * len(RUNS) + len(scenario["outputs"])
    assert scenario["seconds"]["reproduce_again"] < 10


def test_clean_profile_deletes_only_what_git_does_not_track(tmp_path):
    """With the default PROFILE=paper the profile's folder holds the committed runs, snapshot and
    tables: clean-profile removes the receipts and logs beside them and leaves the checkout clean."""
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", "--no-hardlinks", str(ROOT), str(clone)], check=True)
    receipt = clone / "results/paper/receipts/train/nominal-seed0.json"
    log = clone / "results/paper/logs/train-nominal-seed0.log"
    for path in (receipt, log):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("{}\n")
    tracked = subprocess.run(["git", "ls-files", "results/paper", "paper_figures/paper"], cwd=clone, check=True,
                             capture_output=True, text=True).stdout.split()
    assert tracked
    done = subprocess.run(["make", "-C", str(clone), "--no-print-directory", "clean-profile"], env=clean_env(),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "removed results/paper/receipts/" in done.stdout and "removed results/paper/logs/" in done.stdout
    assert not receipt.exists() and not log.exists()
    assert all((clone / path).exists() for path in tracked)
    status = subprocess.run(["git", "status", "--porcelain"], cwd=clone, check=True, capture_output=True, text=True)
    assert status.stdout == ""


def test_a_job_of_a_committed_profile_refuses_a_dirty_tree_unless_told(tmp_path):
    """A paper run's code must be in a commit: from a tree with uncommitted changes the job stops
    before the store, naming the way out; with --allow-dirty it runs and says so in its tags."""
    import sys

    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    (clone / "README.md").write_text("changed\n")
    results = tmp_path / "r"
    argv = [sys.executable, "-m", "study", "train", "--profile", "paper", "--episodes", "2", "--no-progress",
            "--results-dir", str(results)]
    refused = subprocess.run(argv, cwd=clone, env=clean_env(), capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "uncommitted changes" in refused.stderr and "--allow-dirty" in refused.stderr
    assert not results.exists()
    allowed = subprocess.run([*argv, "--allow-dirty"], cwd=clone, env=clean_env(), capture_output=True, text=True,
                             timeout=300)
    assert allowed.returncode == 0, allowed.stderr[-2000:]
    receipt = json.loads((results / "paper/receipts/train/nominal-seed0.json").read_text())
    run = tracking.get_run(receipt["run_id"], results)
    assert run.data.tags[tracked_run.TAG_COMMIT].endswith("-dirty") and "--allow-dirty" in run.data.tags[tracked_run.TAG_COMMAND]
