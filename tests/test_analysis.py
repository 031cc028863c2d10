"""The analysis package against a real smoke store built with the study's own CLI (no mocks of MLflow).

One store per module: every agent kind trained for the smoke profile's seeds, then evaluated in
every environment. Tests that change a store (a failed run, a duplicate, a snapshot) work on a
copy, so the shared one stays complete and snapshot-free.
"""

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from analysis import cli, loader, report, table  # noqa: E402
from study import cli as study_cli  # noqa: E402
from study import tracked_run, tracking  # noqa: E402
from study.config import AGENT_KINDS, EVAL_ENVIRONMENTS, PROFILES, get_profile  # noqa: E402

SMOKE = PROFILES["smoke"]
TABLE_FILES = ["summary.csv", "summary.md", "summary.tex", "tests.csv", "convergence.csv"]
FIGURE_FILES = [f"{name}.{fmt}" for name in ("convergence", "histograms-l1", "histograms-l2", "controls")
                for fmt in ("png", "pdf")]


@pytest.fixture(autouse=True)
def _default_store(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """results dir of a complete smoke study: 3 kinds x smoke seeds trained, all evaluated."""
    with pytest.MonkeyPatch.context() as patch:
        patch.delenv("MLFLOW_TRACKING_URI", raising=False)
        results = tmp_path_factory.mktemp("store") / "results"
        for kind in AGENT_KINDS:
            for seed in SMOKE.seeds:
                assert study_cli.main(["train", "--agent", kind, "--seed", str(seed), "--profile", "smoke",
                                       "--results-dir", str(results), "--no-progress"]) == 0
        assert study_cli.main(["evaluate", "--profile", "smoke", "--results-dir", str(results), "--no-progress"]) == 0
        yield results


@pytest.fixture
def store_copy(store, tmp_path):
    """A private copy of the store (its artifacts stay where the experiment says they are)."""
    copy = tmp_path / "results"
    shutil.copytree(store, copy)
    return copy


def _finished(results, stage, **tags):
    return tracking.finished_runs("smoke", stage, results, **tags)


def _files(*folders) -> dict[str, bytes]:
    out = {}
    for folder in folders:
        for path in sorted(Path(folder).rglob("*")):
            if path.is_file() and path.suffix in (".csv", ".md", ".tex", ".png", ".pdf", ".parquet"):
                out[str(path.relative_to(folder))] = path.read_bytes()
    return out


# --------------------------------------------------------------------------- loader


def test_loader_builds_tidy_tables(store):
    tables = loader.build_tables(PROFILES["smoke"], store)
    train, evaluation = tables["train"], tables["eval"]
    assert list(train.columns) == loader.TRAIN_COLUMNS
    assert list(evaluation.columns) == loader.EVAL_COLUMNS
    n_cells = len(AGENT_KINDS) * len(SMOKE.seeds)
    assert len(train) == n_cells * SMOKE.train_episodes
    assert len(evaluation) == n_cells * len(EVAL_ENVIRONMENTS) * SMOKE.eval_episodes
    assert set(train["kind"]) == set(AGENT_KINDS) and set(evaluation["environment"]) == set(EVAL_ENVIRONMENTS)
    np.testing.assert_allclose(train["return_scaled"], train["return"] / 100)
    np.testing.assert_allclose(evaluation["return_scaled"], evaluation["return"] / 100)
    assert train.groupby(["kind", "seed"])["episode"].apply(lambda e: list(e) == list(range(1, len(e) + 1))).all()
    # paired design: every agent saw the same environment seeds
    seeds = evaluation.groupby(["environment", "kind"])["env_seed"].apply(tuple)
    for environment in EVAL_ENVIRONMENTS:
        assert len(set(seeds.loc[environment])) == 1
    # evaluations link to the training run the loader chose
    chosen = dict(zip(zip(train["kind"], train["seed"]), train["run_id"]))
    linked = dict(zip(zip(evaluation["kind"], evaluation["seed"]), evaluation["training_run_id"]))
    assert linked == chosen
    assert evaluation.loc[evaluation["environment"] == "nominal", "attack_delta_norm"].isna().all()
    assert evaluation.loc[evaluation["environment"] == "mas-l1", "attack_delta_norm"].notna().all()


def test_missing_cells_are_all_named_and_nothing_is_written(store_copy, tmp_path, capsys):
    store = tracking.client(store_copy)
    evaluation = _finished(store_copy, "evaluate", agent_kind="nominal", environment="mas-l1")[0]
    store.set_terminated(evaluation.info.run_id, "FAILED")  # a failed run never fills a cell
    with pytest.raises(loader.MissingRunsError) as error:
        loader.select_runs(PROFILES["smoke"], store_copy)
    assert "evaluate nominal seed 0 in mas-l1" in str(error.value)
    training = _finished(store_copy, "train", agent_kind="robust-l2")[0]
    store.set_terminated(training.info.run_id, "KILLED")
    with pytest.raises(loader.MissingRunsError) as error:
        loader.select_runs(PROFILES["smoke"], store_copy)
    message = str(error.value)
    assert "train robust-l2 seed 0" in message and "evaluate nominal seed 0 in mas-l1" in message
    assert "\n" not in message

    figures = tmp_path / "figures"
    capsys.readouterr()
    assert cli.main(["all", "--profile", "smoke", "--results-dir", str(store_copy),
                     "--figures-dir", str(figures)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "train robust-l2 seed 0" in err and "mas-l1" in err
    assert not figures.exists()
    assert not (store_copy / "smoke" / "summary.csv").exists()
    assert not any((store_copy / "smoke").glob("*.parquet"))


def test_a_profile_without_its_runs_is_refused(store, tmp_path, capsys):
    with pytest.raises(tracking.StoreError, match="mas-robust-rl-quick"):
        loader.select_runs(PROFILES["quick"], store)
    assert cli.main(["histograms", "--profile", "quick", "--results-dir", str(store),
                     "--figures-dir", str(tmp_path / "f")]) == 2
    assert "mas-robust-rl-quick" in capsys.readouterr().err
    assert cli.main(["table", "--profile", "nope", "--results-dir", str(store)]) == 2
    err = capsys.readouterr().err
    assert "unknown profile 'nope'" in err and err.strip().count("\n") == 0
    assert not (tmp_path / "f").exists()


def test_superseded_config_is_noted_and_duplicate_is_refused(store_copy, capsys):
    older = _finished(store_copy, "evaluate", agent_kind="robust-l1", environment="nominal")[0].info.run_id
    assert study_cli.main(["evaluate", "--profile", "smoke", "--results-dir", str(store_copy), "--agent", "robust-l1",
                           "--seed", "0", "--environments", "nominal", "--policy-seed", "1", "--no-progress"]) == 0
    capsys.readouterr()
    tables = loader.build_tables(PROFILES["smoke"], store_copy, parts=("eval",))
    note = capsys.readouterr().err
    assert older in note and "robust-l1-seed0 in nominal" in note
    newest = _finished(store_copy, "evaluate", agent_kind="robust-l1", environment="nominal")[0].info.run_id
    cell = tables["eval"][(tables["eval"]["kind"] == "robust-l1") & (tables["eval"]["environment"] == "nominal")]
    assert set(cell["run_id"]) == {newest}
    # the job's receipt names the new run and still every other environment's (make and export go by it)
    receipt = json.loads((store_copy / "smoke/receipts/evaluate/robust-l1-seed0.json").read_text())
    assert set(receipt["environments"]) == {*EVAL_ENVIRONMENTS, "nominal-p1"}  # a cell per policy seed
    assert receipt["environments"]["nominal-p1"]["run_id"] == newest
    assert receipt["environments"]["nominal"]["run_id"] == older

    # a second training of the same config (a job rerun by hand): the loader cannot tell which one is meant
    assert study_cli.main(["train", "--agent", "nominal", "--seed", "0", "--profile", "smoke",
                           "--results-dir", str(store_copy), "--no-progress"]) == 0
    ids = [run.info.run_id for run in _finished(store_copy, "train", agent_kind="nominal", seed="0")]
    assert len(ids) == 2
    with pytest.raises(loader.DuplicateRunsError) as error:
        loader.select_runs(PROFILES["smoke"], store_copy, evaluations=False)
    assert all(run_id in str(error.value) for run_id in ids)
    assert "train nominal-seed0" in str(error.value)


def test_a_rerun_evaluation_job_replaces_the_runs_of_its_killed_attempt(store_copy):
    # An evaluation job killed between two cells leaves FINISHED runs and no receipt, and make
    # reruns the whole job: the rerun must not leave two FINISHED runs of one cell.
    before = {run.info.run_id for run in _finished(store_copy, "evaluate", agent_kind="nominal")}
    assert study_cli.main(["evaluate", "--profile", "smoke", "--results-dir", str(store_copy), "--agent", "nominal",
                           "--seed", "0", "--no-progress"]) == 0
    after = _finished(store_copy, "evaluate", agent_kind="nominal")
    assert len(after) == len(before) and not before & {run.info.run_id for run in after}
    store = tracking.client(store_copy)
    replaced = {store.get_run(run_id).data.tags[tracked_run.TAG_SUPERSEDED_BY] for run_id in before}
    assert replaced == {run.info.run_id for run in after}
    assert {store.get_run(run_id).info.status for run_id in before} == {"KILLED"}
    selection = loader.select_runs(PROFILES["smoke"], store_copy)  # no duplicate
    assert {record.run_id for key, record in selection.evaluate.items() if key[0] == "nominal"} == replaced
    # other agents' evaluations, and evaluations of another config, are left alone
    assert all(run.info.status == "FINISHED" for run in _finished(store_copy, "evaluate", agent_kind="robust-l1"))


# --------------------------------------------------------------------------- commands


def test_commands_write_their_files_and_reruns_are_byte_identical(store_copy, tmp_path):
    figures = tmp_path / "figures"
    common = ["--profile", "smoke", "--results-dir", str(store_copy), "--figures-dir", str(figures)]
    assert cli.main(["all", *common]) == 0
    results = store_copy / "smoke"
    for name in TABLE_FILES + [loader.TRAIN_FILE, loader.EVAL_FILE]:
        assert (results / name).stat().st_size > 0, name
    for name in FIGURE_FILES:
        assert (figures / "smoke" / name).stat().st_size > 0, name
    first = _files(results, figures)
    assert not [name for name in first if ".tmp" in name]

    summary = pd.read_csv(results / "summary.csv")
    assert list(summary.columns) == table.SUMMARY_COLUMNS
    assert (summary["section"] == "table1").sum() == 8
    assert (summary["section"] == "controls").sum() == len(AGENT_KINDS) * len(EVAL_ENVIRONMENTS)
    tests = pd.read_csv(results / "tests.csv")
    assert list(tests.columns) == table.TESTS_COLUMNS
    assert len(tests) == 3 * len(table.comparisons())
    assert (tests["p_holm"].dropna() >= tests["p"].dropna() - 1e-12).all()
    convergence = pd.read_csv(results / "convergence.csv")
    assert list(convergence["kind"]) == list(AGENT_KINDS)
    assert convergence["window"].eq(min(100, SMOKE.train_episodes)).all()
    markdown = (results / "summary.md").read_text()
    for heading in ("## Table I, l1 projection", "## Table I, l2 projection", "## Controls", "## Significance tests",
                    "## What these seeds can detect"):
        assert heading in markdown
    assert str(tmp_path) not in markdown and str(store_copy) not in (results / "summary.tex").read_text()

    # the store rebuilt into a fresh snapshot, then every step on its own: the same bytes
    assert cli.main(["snapshot", *common]) == 0
    for command in ("convergence", "histograms", "controls", "table", "figures"):
        assert cli.main([command, *common]) == 0
    assert _files(results, figures) == first

    # steps read the snapshot: they run without the store, and refuse an incomplete snapshot
    (store_copy / "mlflow.db").rename(store_copy / "moved.db")
    assert cli.main(["table", *common]) == 0
    assert _files(results, figures) == first
    partial = pd.read_parquet(results / loader.EVAL_FILE)
    loader.write_parquet_atomic(partial[partial["environment"] != "random-l2"], results / loader.EVAL_FILE)
    before = (results / "summary.csv").read_bytes()
    assert cli.main(["table", *common]) == 2
    assert (results / "summary.csv").read_bytes() == before


# --------------------------------------------------------------------------- table, with seven seeds


def _synthetic_eval(n_seeds=7, episodes=20, seed=0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for kind in AGENT_KINDS:
        for s in range(n_seeds):
            for environment in EVAL_ENVIRONMENTS:
                drop = 1.5 if (kind == "nominal" and environment.startswith("mas")) else 0.0
                values = rng.normal(2.2 - drop, 0.7, episodes)
                rows.append(pd.DataFrame({"kind": kind, "seed": s, "environment": environment,
                                          "episode": np.arange(1, episodes + 1), "return_scaled": values,
                                          "attack_delta_norm": np.nan if environment == "nominal" else 1.0}))
    return pd.concat(rows, ignore_index=True)


def test_table_with_seven_seeds():
    eval_df = _synthetic_eval()
    summary = table.summary_table(eval_df, n_resamples=200)
    row = summary[(summary["section"] == "table1") & (summary["projection"] == "l1")
                  & (summary["agent"] == "nominal") & (summary["environment"] == "mas-l1")].iloc[0]
    assert (row["n_episodes"], row["n_seeds"], row["paper_mean"], row["paper_std"]) == (140, 7, 0.74, 1.33)
    assert row["ci_low"] < row["mean"] < row["ci_high"]
    tests = table.tests_table(eval_df)
    seeds = tests[tests["unit"] == "seed means"]
    assert (seeds[["n_a", "n_b"]] == 7).all().all()
    np.testing.assert_allclose(seeds["mde_cohens_d"], 1.63, atol=0.01)
    strong = tests[(tests["question"] == "robust-l1 vs nominal agent in mas-l1 env")]
    assert strong["significant_holm"].all() and (strong["difference"] > 1).all()
    assert (tests["p_holm"] >= tests["p"] - 1e-12).all()
    markdown = report.summary_markdown(summary, tests, "paper", mde=table.minimum_detectable_effects(eval_df))
    assert "1.63 pooled standard deviations" in markdown and "weak evidence" in markdown
    latex = report.summary_latex(summary)
    assert latex.count("\\begin{tabular}") == 2 and "$0.74\\pm1.33$" in latex
    assert get_profile("paper").seeds == tuple(range(7))


def test_a_preliminary_look_at_some_seeds_writes_apart_from_the_study(tmp_path, capsys):
    """`--seeds`: the quick profile with only seed 0 of its 2 trained is refused, unless asked for seed 0."""
    results, figures = tmp_path / "results", tmp_path / "figures"
    for kind in AGENT_KINDS:
        assert study_cli.main(["train", "--agent", kind, "--seed", "0", "--profile", "quick", "--episodes", "12",
                               "--results-dir", str(results), "--no-progress"]) == 0
    assert study_cli.main(["evaluate", "--profile", "quick", "--episodes", "4", "--results-dir", str(results),
                           "--no-progress"]) == 0
    common = ["--profile", "quick", "--results-dir", str(results), "--figures-dir", str(figures)]
    assert cli.main(["table", *common]) == 2
    assert "seed 1" in capsys.readouterr().err
    assert cli.main(["table", *common, "--seeds", "7"]) == 2
    assert "not seeds of profile" in capsys.readouterr().err

    assert cli.main(["all", *common, "--seeds", "0"]) == 0
    partial = results / "partial" / "seeds-0" / "quick"
    assert (partial / "summary.md").read_text().startswith("> Preliminary: seeds [0] of the profile's [0, 1]")
    assert (figures / "partial" / "seeds-0" / "quick" / "histograms-l1.png").exists()
    assert not (results / "quick" / "summary.md").exists()  # the full study's place stays empty
    assert "MLFLOW_TRACKING_URI" not in os.environ


def test_findings_page_on_a_synthetic_seven_seed_table():
    from analysis import findings

    eval_df = _synthetic_eval()
    # the robust-l2 agents lose 1.5 in the nominal environment: that claim must come out as not holding
    worse = (eval_df["kind"] == "robust-l2") & (eval_df["environment"] == "nominal")
    eval_df.loc[worse, "return_scaled"] -= 1.5
    summary = table.summary_table(eval_df, n_resamples=200)
    tests = table.tests_table(eval_df)
    def convergence_of(l1_seeds, l2_seeds):
        return pd.DataFrame({"kind": ["nominal", "robust-l1", "robust-l2"], "convergence_episode": [1000, 4000, 8000],
                             "final_level": [2.2, 2.1, 1.9], "n_episodes": [15_000] * 3,
                             "seed_convergence_episodes": ["900 " * 7, l1_seeds, l2_seeds]})

    def convergence_verdict(l1_seeds, l2_seeds):
        page = findings.findings_markdown(summary, tests, convergence_of(l1_seeds, l2_seeds), "paper")
        line = next(line for line in page.splitlines() if "converges before" in line)
        return line.split("|")[-2].strip()

    # seven seeds each way, every l1 seed earlier: p = 2 / 3432, holds
    assert convergence_verdict("4000 4100 4200 4300 4400 4500 4600", "8000 8100 8200 8300 8400 8500 8600") == "holds"
    assert convergence_verdict("8000 8100 8200 8300 8400 8500 8600", "4000 4100 4200 4300 4400 4500 4600").startswith(
        "does not hold")
    assert convergence_verdict("4000 9000 5000 8000 6000 7000 4500", "8000 4200 7500 5200 6100 4800 7900") == (
        "cannot tell at 7 seeds")
    # a seed marked in the last tenth of training found no plateau: no verdict on "when"
    assert convergence_verdict("4000 4100 4200 4300 4400 4500 14_990".replace("_", ""),
                               "8000 8100 8200 8300 8400 8500 8600").startswith("cannot tell: no plateau")
    page = findings.findings_markdown(summary, tests, convergence_of("4000 " * 7, "8000 " * 7), "paper")
    rows = {tuple(cell.strip() for cell in line.split("|")[1:3]): line.split("|")[-2].strip()
            for line in page.splitlines() if line.startswith("| ") and "claim" not in line}
    assert rows[("the attack hurts the nominal agent", "l1")] == "holds"
    assert rows[("the attack hurts the nominal agent", "l2")] == "holds"
    assert rows[("adversarial training makes the agent robust to the attack", "l1")] == "holds"
    assert rows[("robust agents keep their nominal performance", "l1")].startswith("cannot tell at 7 seeds")
    assert rows[("robust agents keep their nominal performance", "l2")] == "does not hold"
    assert "0.74" in page and "[" in page  # the paper's value and our CI stand beside each other


def test_budget_mismatch_is_noted():
    eval_df = _synthetic_eval(n_seeds=2, episodes=3)
    eval_df["training_budget"] = np.where(eval_df["kind"] == "nominal", "", "0.5")
    eval_df["eval_budget"] = "1.0"
    notes = table.budget_mismatches(eval_df)
    assert "robust-l1 in mas-l1: trained at budget 0.5, evaluated at 1.0" in notes
    assert not any(note.startswith("nominal") for note in notes)
    eval_df["training_budget"] = np.where(eval_df["kind"] == "nominal", "", "1.0")
    assert table.budget_mismatches(eval_df) == []


# --------------------------------------------------------------------------- the committed study

COMMITTED = Path(__file__).resolve().parents[1] / "results" / "paper"


def test_the_committed_paper_tables_rerun_from_the_committed_snapshot_byte_for_byte(tmp_path):
    # What a fresh clone does: no store, no receipts, only the snapshot; the tables come back exactly.
    results = tmp_path / "results"
    (results / "paper").mkdir(parents=True)
    for name in (loader.TRAIN_FILE, loader.EVAL_FILE):
        shutil.copy(COMMITTED / name, results / "paper" / name)
    assert cli.main(["table", "--profile", "paper", "--results-dir", str(results),
                     "--figures-dir", str(tmp_path / "figures")]) == 0
    assert not (results / "mlflow.db").exists()
    for name in [*TABLE_FILES, "findings.md"]:
        assert (results / "paper" / name).read_bytes() == (COMMITTED / name).read_bytes(), name


def test_the_committed_sweep_reruns_from_its_committed_snapshot_byte_for_byte(tmp_path):
    results = tmp_path / "results"
    (results / "paper").mkdir(parents=True)
    shutil.copy(COMMITTED / "sweep_episodes.parquet", results / "paper" / "sweep_episodes.parquet")
    assert cli.main(["sweep", "--profile", "paper", "--results-dir", str(results),
                     "--figures-dir", str(tmp_path / "figures")]) == 0
    assert not (results / "mlflow.db").exists()
    for name in ("sweep.md", "sweep.csv"):
        assert (results / "paper" / name).read_bytes() == (COMMITTED / name).read_bytes(), name
    assert (tmp_path / "figures" / "paper" / "robustness-curves.png").stat().st_size > 10_000


def test_the_committed_released_page_reruns_from_its_committed_snapshot_byte_for_byte(tmp_path):
    """results/released/ (the authors' released agent) as a fresh clone has it: its snapshot and the
    paper study's; every committed table, page and figure comes back exactly, without a store."""
    from analysis import released

    committed = COMMITTED.parent / "released"
    figures = COMMITTED.parents[1] / "paper_figures" / "released"
    results = tmp_path / "results"
    (results / "released").mkdir(parents=True)
    (results / "paper").mkdir()
    for name in released.SNAPSHOT_FILES.values():
        shutil.copy(committed / name, results / "released" / name)
    shutil.copy(COMMITTED / loader.EVAL_FILE, results / "paper" / loader.EVAL_FILE)
    assert cli.main(["released", "--results-dir", str(results), "--figures-dir", str(tmp_path / "figures")]) == 0
    # the folder also holds the pages of the released agents under other attacks (PAGES_FROM_SNAPSHOTS)
    written = [p for p in (results / "released").iterdir() if p.suffix in (".md", ".csv")]
    assert {p.name for p in written} >= {"released.md", "released_agent.csv", "arms.csv", "selection.csv"}
    for path in written:
        assert path.read_bytes() == (committed / path.name).read_bytes(), path.name
    drawn = list((tmp_path / "figures" / "released").iterdir())
    assert {p.name for p in drawn} >= {"histograms-released.png", "convergence-fitted.png"}
    for path in drawn:
        assert path.read_bytes() == (figures / path.name).read_bytes(), path.name
    assert not (results / "mlflow.db").exists()


PAGES_FROM_SNAPSHOTS = {
    # command: (its folder, its committed snapshots, the other pages' snapshots it reads, its figures)
    "ablation": ("ablation", (loader.TRAIN_FILE, loader.EVAL_FILE), (), ("training-curves.png",)),
    "fast-path": ("fast-path", (loader.TRAIN_FILE, loader.EVAL_FILE), (), ("training-curves.png",)),
    "pushes": ("paper", ("pushes_episodes.parquet",), ("paper/sweep_episodes.parquet",),
               ("pushes-attacks.png", "pushes-directions.png")),
    "learned": ("paper", ("learned_episodes.parquet", "learned_curves.parquet"),
                ("paper/pushes_episodes.parquet", "paper/sweep_episodes.parquet"), ("learned-curves.png",)),
    "las": ("paper", ("las_episodes.parquet", "las_felt.parquet"), ("paper/eval_episodes.parquet",), ("las-attacks.png",)),
    "released-las": ("released", ("las_episodes.parquet",), (), ("las-attacks.png",)),
    "released-learned": ("released", ("learned_episodes.parquet", "learned_curves.parquet"), ("released/pushes_episodes.parquet",), ()),
    "faithful-las": ("faithful", ("las_episodes.parquet",), (), ("las-attacks.png",)),
    "faithful-learned": ("faithful", ("learned_episodes.parquet", "learned_curves.parquet"), ("faithful/pushes_episodes.parquet",), ()),
    "faithful-pushes": ("faithful", ("pushes_episodes.parquet",), (), ("pushes-attacks.png", "pushes-directions.png")),
    "released-pushes": ("released", ("pushes_episodes.parquet",), (), ("pushes-attacks.png", "pushes-directions.png")),
}


@pytest.mark.parametrize("command", sorted(PAGES_FROM_SNAPSHOTS))
def test_a_committed_page_reruns_from_its_committed_snapshots_byte_for_byte(command, tmp_path):
    """Every number of the page, its prose's included, comes from the data: rebuilt from the committed
    snapshots alone (no store), the page, its tables and its figures are the committed ones exactly."""
    folder, snapshots, others, figures = PAGES_FROM_SNAPSHOTS[command]
    committed = COMMITTED.parent / folder
    results = tmp_path / "results"
    (results / folder).mkdir(parents=True)
    for name in snapshots:
        shutil.copy(committed / name, results / folder / name)
    for name in others:
        (results / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(COMMITTED.parent / name, results / name)
    before = {p.name: p.read_bytes() for p in committed.iterdir() if p.suffix in (".md", ".csv") and p.name != "README.md"}
    assert cli.main([command, "--results-dir", str(results), "--figures-dir", str(tmp_path / "figures")]) == 0
    assert not (results / "mlflow.db").exists()
    written = {name for name in before if (results / folder / name).exists()}
    assert written, f"{command} wrote none of {sorted(before)}"
    for name in sorted(written):
        assert (results / folder / name).read_bytes() == before[name], name
    for name in figures:
        assert ((tmp_path / "figures" / folder / name).read_bytes()
                == (COMMITTED.parents[1] / "paper_figures" / folder / name).read_bytes()), name


def test_rollouts_animate_the_agents_the_receipts_name(store, tmp_path, capsys):
    figures = tmp_path / "figures"
    common = ["--profile", "smoke", "--results-dir", str(store), "--figures-dir", str(figures)]
    assert cli.main(["rollouts", *common]) == 0
    for norm in ("l1", "l2"):
        gif = (figures / "smoke" / f"rollouts-{norm}.gif").read_bytes()
        assert gif.startswith(b"GIF89a") and len(gif) > 10_000
    assert cli.main(["rollouts", *common, "--seed", "5"]) == 2  # no agent of that seed was trained
    assert "no receipts of a trained nominal and robust agent named <kind>-seed5" in capsys.readouterr().err
