"""The study's jobs as Ray tasks: `make reproduce EXECUTOR=ray` (and train, ablation, sweep).

The same jobs as make's (study.plan), on the Ray cluster that RAY_ADDRESS names (Ray's own
convention; without it, a local Ray instance on this machine's cores). Each job is one task: one
CPU, one torch thread, the job's command run inside the Ray worker. The driver, this process on
the submitting machine, keeps as many jobs running as the cluster has CPUs: ready evaluations
first (each starts as soon as its training finished), then the longest training jobs. It alone
writes receipts and logs, so the workers need no shared filesystem, only the tracking server:
each worker writes its job's receipt into a temporary folder and returns it.

A worker lost mid-job (killed, its node gone) is retried by Ray; the killed attempt's MLflow run
stays RUNNING and is never counted. A job that fails on its own is not retried: the driver says
which and exits non-zero once the others are done. Rerunning the command after the driver died
runs only the jobs without a receipt, as make does.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
import time
from pathlib import Path

from study import plan, tracking
from study.atomic import write_bytes_atomic, write_json_atomic
from study.plan import Job
from study.receipts import read_receipt

RETRIES = 3
"""attempts after the first when a job's worker dies (a job's own error is never retried)"""
FORWARDED_ENV = ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD", "MLFLOW_TRACKING_INSECURE_TLS")


def worker_argv(job: Job, results_dir: Path) -> list[str]:
    """The job's command for a worker without the submitting machine's files: the training receipt
    it reads is replaced by the run id the receipt names."""
    argv = list(job.argv)
    for flag, replacement in (("--train-receipt", "--run-id"), ("--init-from-receipt", "--init-from")):
        if flag in argv:
            index = argv.index(flag)
            argv[index:index + 2] = [replacement, read_receipt(argv[index + 1])["run_id"]]
    return argv


def run_job(argv: list[str], receipt_relpath: str) -> tuple[dict, str]:
    """Inside a Ray worker: run `python -m study <argv>` with a temporary results folder; return the
    receipt the job wrote there and the job's output (its log)."""
    from study import cli

    output = io.StringIO()
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(output), contextlib.redirect_stderr(output):
        code = cli.main([*argv, "--results-dir", tmp, "--no-progress"])
        receipt_file = Path(tmp) / receipt_relpath
        receipt = read_receipt(receipt_file) if code == 0 and receipt_file.exists() else None
    if receipt is None:
        raise JobFailed(output.getvalue())
    return receipt, output.getvalue()


class JobFailed(RuntimeError):
    """The job's command failed; the message is its output."""


def priority(job: Job) -> tuple:
    """Sort key: evaluations before training, then the longest training first (robust before nominal)."""
    return (job.stage == "train", -job.episodes, job.kind == "nominal", job.name)


def start_ray(address: str | None, tracking_uri: str):
    """Connect to the cluster at `address` (None: start a local instance); workers get the tracking
    URI and the credentials of this process."""
    import ray

    env = {"MLFLOW_TRACKING_URI": tracking_uri, **{key: os.environ[key] for key in FORWARDED_ENV if key in os.environ}}
    ray.init(address=address, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": env}, configure_logging=False)
    return ray


def run(jobs: list[Job], results_dir: Path, address: str | None = None, out=None) -> int:
    """Run every job without a receipt on Ray; return 0 if all have one at the end, 1 if some
    failed, 2 if some could never run (their training receipts exist nowhere). out: sys.stdout."""
    out = out or sys.stdout
    todo = [job for job in jobs if not job.receipt.exists()]
    if not todo:
        print("nothing to do: every job has its receipt", file=out)
        return 0
    produced = {job.receipt for job in jobs}
    waiting = sorted({str(job.needs) for job in todo if job.needs is not None and not job.needs.exists()
                      and job.needs not in produced})
    if waiting:  # before any cluster starts: these jobs could never run
        print(f"{len(waiting)} training receipt(s) that these jobs read do not exist (train first): "
              + ", ".join(waiting), file=out)
        return 2
    uri = tracking.tracking_uri(results_dir)
    for profile in sorted({job.profile for job in todo}):
        tracking.ensure_experiment(profile, results_dir)  # once, before the workers race for it
    address = address or os.environ.get("RAY_ADDRESS") or None
    ray = start_ray(address, uri)
    try:
        nodes = [node for node in ray.nodes() if node.get("Alive")]
        if len(nodes) > 1 and uri.startswith("sqlite:"):
            raise tracking.StoreError(f"a cluster of {len(nodes)} nodes cannot share the SQLite store {uri}: "
                                      "export MLFLOW_TRACKING_URI=http://... (make tracking-server)")
        slots = max(int(ray.cluster_resources().get("CPU", 1)), 1)
        task = ray.remote(num_cpus=1, max_retries=RETRIES, retry_exceptions=False)(run_job)
        print(f"ray: {len(todo)} jobs on {slots} CPUs of {len(nodes)} node(s), runs to {uri}", file=out, flush=True)
        return _schedule(ray, task, todo, results_dir, slots, out)
    finally:
        ray.shutdown()


def _schedule(ray, task, todo: list[Job], results_dir: Path, slots: int, out) -> int:
    running: dict = {}
    failed: list[Job] = []
    start = time.perf_counter()
    while todo or running:
        blocked = [job for job in todo if job.needs is not None and any(f.receipt == job.needs for f in failed)]
        failed += blocked
        todo = [job for job in todo if job not in blocked]
        ready = sorted((job for job in todo if job.needs is None or job.needs.exists()), key=priority)
        for job in ready[:max(slots - len(running), 0)]:
            todo.remove(job)
            relpath = str(job.receipt.relative_to(results_dir))
            running[task.remote(worker_argv(job, results_dir), relpath)] = job
            print(f"{job.stage} {job.name} ({job.profile}): started on ray", file=out, flush=True)
        if not running:
            break  # what is left waits for a job that failed
        done, _ = ray.wait(list(running), num_returns=1)
        for ref in done:
            job = running.pop(ref)
            job.log.parent.mkdir(parents=True, exist_ok=True)
            try:
                receipt, log = ray.get(ref)
            except Exception as error:  # the job's own failure (its output), or the last of the retries
                failure = error.cause if isinstance(getattr(error, "cause", None), JobFailed) else error
                write_bytes_atomic(job.log, str(failure).encode())
                tail = [line for line in str(failure).splitlines() if line.strip()][-5:]
                print(f"FAILED {job.stage} {job.name}; last lines of {job.log}:", *tail, sep="\n", file=out, flush=True)
                failed.append(job)
                continue
            write_bytes_atomic(job.log, log.encode())
            write_json_atomic(job.receipt, receipt)  # the job's last act, as under make
            print(f"{job.stage} {job.name}: done in {receipt.get('seconds', 0):.0f} s "
                  f"({time.perf_counter() - start:.0f} s since the start)", file=out, flush=True)
    left = failed + todo
    if left:
        print(f"{len(left)} jobs without a receipt: " + ", ".join(f"{j.stage} {j.name}" for j in left), file=out)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m study.cluster", description=__doc__.splitlines()[0])
    parser.add_argument("target", choices=plan.TARGETS, help="the make target whose jobs to run")
    parser.add_argument("--profile", default="paper")
    parser.add_argument("--size", default="full", help="of the ablation: full or smoke")
    parser.add_argument("--results-dir", type=Path, default=tracking.DEFAULT_RESULTS)
    parser.add_argument("--train-flags", default="", help="TRAIN_FLAGS of make")
    parser.add_argument("--eval-flags", default="", help="EVAL_FLAGS of make")
    args = parser.parse_args(argv)
    try:
        jobs = plan.plan(args.target, args.profile, args.results_dir, size=args.size,
                         train_flags=args.train_flags, eval_flags=args.eval_flags)
        return run(jobs, args.results_dir)
    except (ValueError, tracking.StoreError) as error:  # ConfigError is a ValueError
        print(f"python -m study.cluster: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
