"""The analysis's command line: `python -m analysis <command> [flags]`, the commands below.

Every step reads the snapshot (`results/<profile>/{train,eval}_episodes.parquet`) and builds
it from the tracking store only when it is missing (`snapshot` or `--rebuild-snapshot` rebuild it).
Outputs are computed in memory first and written only when all of them succeeded, each one
atomically (temporary file, then rename); bad input or missing runs print one line and exit 2
without writing anything. Reruns on the same runs give byte-identical files.

  snapshot     results/<p>/train_episodes.parquet, eval_episodes.parquet
  convergence  <figures>/<p>/convergence.{png,pdf} (the table step writes convergence.csv)
  histograms   <figures>/<p>/histograms-l1.{png,pdf}, histograms-l2.{png,pdf}
  controls     <figures>/<p>/controls.{png,pdf}
  figures      convergence, histograms and controls figures
  table        results/<p>/summary.csv, summary.md, summary.tex, tests.csv, convergence.csv, findings.md
  all          every output above
  sweep        results/<p>/sweep.{md,csv}, sweep_episodes.parquet, <figures>/<p>/robustness-curves.{png,pdf}
  pushes       results/<p>/pushes.{md,csv}, pushes_claims.csv, pushes_directions.csv, pushes_episodes.parquet,
               <figures>/<p>/pushes-attacks.{png,pdf}, pushes-directions.{png,pdf} (the fixed pushes; needs the sweep)
  learned      results/<p>/learned.{md,csv}, learned_claims.csv, learned_episodes.parquet, learned_curves.parquet,
               <figures>/<p>/learned-curves.{png,pdf} (the learned adversaries; needs the sweep and the pushes)
  las          results/<p>/las.{md,csv}, las_claims.csv, las_felt.csv, las_episodes.parquet, las_felt.parquet,
               <figures>/<p>/las-attacks.{png,pdf} (LAS beside MAS, and what the lander feels of each; needs the
               study's snapshot)
  rollouts     <figures>/<p>/rollouts-l1.gif, rollouts-l2.gif (2 x 2 animations; needs the store's agents)
  ablation     results/ablation/ablation.{md,csv}, ablation_tests.csv, diagnostics.csv,
               <figures>/ablation/training-curves.{png,pdf} (the ablation's own runs)
  released     results/released/released.md, released_agent.csv, calibration.csv, arms.csv, arms_tests.csv,
               selection.csv, curves.csv, <figures>/released/histograms-released.{png,pdf},
               convergence-<arm>.{png,pdf} (the authors' released agent)
  fast-path    results/fast-path/fast-path.{md,csv}, <figures>/fast-path/training-curves.{png,pdf}
               (the fast update path against the reference)
  faithful     results/faithful/faithful.{md,csv} (claim 2 over 10 seeds, the analysis planned before the runs)
  faithful-pushes results/faithful/pushes.{md,csv}, pushes_claims.csv, pushes_directions.csv,
               pushes_episodes.parquet, <figures>/faithful/pushes-attacks.{png,pdf}, pushes-directions.{png,pdf}
               (claim 2's agents under the fixed pushes)
  released-pushes the same under results/released/ and <figures>/released/ (the released agent and the
               paper-length arm under the fixed pushes)
  faithful-las results/faithful/las.{md,csv}, las_claims.csv, las_episodes.parquet,
               <figures>/faithful/las-attacks.{png,pdf} (claim 2's agents under LAS)
  released-las the same under results/released/ and <figures>/released/ (the released agent and the
               paper-length arm's best snapshots under LAS)
  faithful-learned results/faithful/learned.{md,csv}, learned_claims.csv, learned_episodes.parquet,
               learned_curves.parquet (claim 2's agents under learned adversaries; needs its pushes page's snapshot)
  released-learned the same under results/released/ (the released agent and the paper-length arm)
  edge-pilot   results/partial/learned-edge-pilot/pilot.{md,csv} (the full-strength adversary's pilot: its setting)
  faithful-noise results/faithful/noise.{md,csv}, noise_levels.csv, noise_eval_episodes.parquet,
               noise_pushes_episodes.parquet, <figures>/faithful/noise-levels.{png,pdf} (claim 2's noise-trained
               control; reads the faithful arm's and its pushes' snapshots)
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import sys
from pathlib import Path

import pandas as pd

from analysis import loader
from study.atomic import write_bytes_atomic
from study.config import PROFILES, ConfigError, EvalConfig, Profile, agent_name, get_profile
from study.oneline import OneLineParser
from study.receipts import ReceiptError
from study.tracking import DEFAULT_RESULTS, StoreError

DEFAULT_FIGURES = Path("paper_figures")
COMMANDS = ("snapshot", "convergence", "histograms", "controls", "figures", "table", "all")
FIGURE_FORMATS = {
    "png": {"Software": None},
    "pdf": {"CreationDate": None, "Creator": None, "Producer": None},
}
"""formats of every figure and the metadata that would otherwise carry versions or timestamps"""
NEEDS = {
    "convergence": ("train",), "histograms": ("eval",), "controls": ("eval",), "figures": ("train", "eval"),
    "table": ("train", "eval"), "all": ("train", "eval"),
}


def _common(sub: argparse.ArgumentParser, *, profile: bool = True, figures: bool = True, rebuild: str = "",
            seeds: str = "", available: str = "") -> None:
    """The flags the analysis steps share, declared once; a step takes those it uses."""
    if profile:
        sub.add_argument("--profile", default="paper", help=f"one of {', '.join(PROFILES)} (default: paper)")
    sub.add_argument("--results-dir", type=Path, default=DEFAULT_RESULTS,
                     help="folder of the tracking store and of the tables (default: $STUDY_RESULTS_DIR or results)")
    if figures:
        sub.add_argument("--figures-dir", type=Path, default=DEFAULT_FIGURES,
                         help="folder of the figures (default: paper_figures)")
    if rebuild:
        sub.add_argument("--rebuild-snapshot", action="store_true", help=rebuild)
    if seeds:
        sub.add_argument("--seeds", type=int, nargs="+",
                         help=f"a preliminary look at only these seeds of the profile, while the others {seeds}; "
                              "everything is written under <results>/partial/seeds-.../ and "
                              "<figures>/partial/seeds-.../, never over the full study's outputs")
    if available:
        sub.add_argument("--available", action="store_true",
                         help=f"a preliminary look at the jobs evaluated so far, written under <results>/partial/{available}/ "
                              f"and <figures>/partial/{available}/")


def make_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m analysis", description=__doc__.splitlines()[0],
                           formatter_class=argparse.RawDescriptionHelpFormatter,
                           epilog="\n".join(__doc__.splitlines()[1:]))
    commands = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    helps = {
        "snapshot": "rebuild the parquet snapshot from the tracking store",
        "convergence": "training convergence plot (paper Fig. 3)",
        "histograms": "2 x 2 reward histograms per projection (paper Fig. 4)",
        "controls": "supplementary figure: every agent in all five environments",
        "figures": "convergence, histograms and controls figures",
        "table": "summary table (Table I), controls, significance tests, convergence.csv",
        "all": "every table and figure",
    }
    rebuild = "rebuild the snapshot from the store before the analysis"
    for name in COMMANDS:
        _common(commands.add_parser(name, help=helps[name]), rebuild="" if name == "snapshot" else rebuild,
                seeds="train")
    _common(commands.add_parser("sweep", help="robustness curves of the budget sweep and the budgets where agents fail"),
            rebuild="rebuild the sweep's snapshot from the store", seeds="run")
    preliminary_pages = (  # name, help, what its snapshot is, what --available reads, where it writes
        ("pushes", "the fixed pushes: the worst push of the budget against MAS, robust against nominal under it "
         "(docs/method.md, section 13)", "the pushes' snapshot", "the budgets whose jobs are all done", PUSHES_AVAILABLE),
        ("learned", "the learned adversaries beside the fixed pushes: the claims under the strongest attack found "
         "(docs/method.md, section 13)", "the learned adversaries' snapshots",
         "the (budget, adversary seed) cells whose jobs are all done", LEARNED_AVAILABLE),
        ("las", "LAS, the authors' look-ahead attack, beside MAS: at a matched budget and at theirs, Table I's claims "
         "under it (docs/method.md, section 14)", "the LAS snapshot", "the budgets whose jobs are all done", LAS_AVAILABLE))
    for name, helped, snapshot, complete, folder in preliminary_pages:
        sub = commands.add_parser(name, help=helped)
        _common(sub, rebuild=f"rebuild {snapshot} from the store")
        sub.add_argument("--available", action="store_true",
                         help=f"a preliminary look at {complete}, written under <results>/{folder}/ and <figures>/{folder}/")
    sub = commands.add_parser("edge-pilot", help="the full-strength adversary's pilot: which setting the full-strength "
                              "adversaries run at (docs/method.md, section 16), from the pilot jobs' receipts")
    sub.add_argument("--results-dir", type=Path, default=Path("results"), help="the results folder (default: results)")
    sub = commands.add_parser("rollouts", help="2 x 2 animations per norm: nominal/robust agent, nominal/attacked env")
    _common(sub)
    sub.add_argument("--seed", type=int, help="training seed of the agents (default: the profile's first)")
    sub.add_argument("--env-seed", type=int, default=EvalConfig.env_seed,
                     help=f"environment seed of every panel (default: {EvalConfig.env_seed}, the evaluation's first)")
    sub.add_argument("--variant", default="", help="an ablation arm (with --profile ablation), e.g. authors-head")
    sub.add_argument("--learned-budget", type=float, metavar="B",
                     help="instead of MAS, each agent under its own learned adversary (seed 0) of budget B: "
                          "rollouts-learned-<norm>-b<B>.gif (make learned-jobs first)")
    for name, helped in (("released", "the authors' released agent: its table, the calibration, the robust arms"),
                         ("ablation", "the ablation's tables, diagnostics and training curves"),
                         ("fast-path", "does the fast update path learn as the reference does (docs/method.md, section 11)"),
                         ("faithful", "claim 2 over 10 seeds of the authors' recipe (docs/method.md, section 12)"),
                         ("faithful-pushes", "claim 2's agents under the fixed pushes: robust to the worst push of the "
                          "ball? (docs/method.md, section 13)"),
                         ("released-pushes", "the authors' released agent and the paper-length arm under the fixed "
                          "pushes (docs/method.md, section 13)"),
                         ("faithful-las", "claim 2's agents under LAS matched to MAS (docs/method.md, section 14)"),
                         ("released-las", "the authors' released agent and the paper-length arm's best snapshots under "
                          "LAS (docs/method.md, section 14)"),
                         ("faithful-learned", "claim 2's agents under learned adversaries beside their pushes "
                          "(docs/method.md, section 13)"),
                         ("faithful-noise", "claim 2's control: the faithful recipe trained under noise of the same "
                          "size, beside the MAS-trained and nominal agents (docs/method.md, section 15)"),
                         ("released-learned", "the released agent and the paper-length arm under learned adversaries "
                          "beside their pushes (docs/method.md, section 13)")):
        sub = commands.add_parser(name, help=helped)
        sub.add_argument("--size", default="full", choices=("full", "smoke"), help=f"the {name} experiment's size (default: full)")
        _common(sub, profile=False, rebuild="rebuild the snapshot from the store", available=name)
    return parser


def run_ablation(results_dir: Path, figures_dir: Path, size: str, rebuild: bool, available: bool = False) -> list[Path]:
    """The ablation's outputs, from its snapshot (built from the store when missing or asked for).

    available: only the jobs evaluated so far, always from the store, written apart under partial/.
    """
    from analysis import ablation
    from study import ablation as study_ablation

    root = Path(results_dir) / ("partial/ablation" if available else "ablation")
    figures_root = Path(figures_dir) / ("partial/ablation" if available else "ablation")
    paths = {"train": root / ablation.TRAIN_FILE, "eval": root / ablation.EVAL_FILE}
    if available or rebuild or not all(path.exists() for path in paths.values()):
        tables = ablation.load(results_dir, size, available_only=available)
        for part, path in paths.items():
            loader.write_parquet_atomic(tables[part], path)
    tables = {part: pd.read_parquet(path) for part, path in paths.items()}
    preliminary = ""
    if available:
        done = tables["eval"][["arm", "kind", "seed"]].drop_duplicates()
        preliminary = (f"{len(done)} of {len(study_ablation.jobs(size))} jobs of the ablation, those evaluated "
                       "so far (`python -m analysis ablation --available`); `make ablation` writes the full one "
                       "under results/ablation/.")
    return list(paths.values()) + write_products(ablation.outputs(tables, size, preliminary), root, figures_root)


def run_fast_path(results_dir: Path, figures_dir: Path, size: str, rebuild: bool, available: bool = False) -> list[Path]:
    """The fast-path experiment's page, from its snapshot (built from the store when missing or
    asked for); available: the jobs evaluated so far, always from the store, written apart under partial/."""
    from analysis import fast_path
    from study.plan import FAST_PATH

    root = Path(results_dir) / (f"partial/{FAST_PATH}" if available else FAST_PATH)
    figures_root = Path(figures_dir) / (f"partial/{FAST_PATH}" if available else FAST_PATH)
    paths = {part: root / name for part, name in fast_path.SNAPSHOT_FILES.items()}
    if available or rebuild or not all(path.exists() for path in paths.values()):
        tables = fast_path.load(results_dir, size, available_only=available)
        for part, path in paths.items():
            loader.write_parquet_atomic(tables[part], path)
    tables = {part: pd.read_parquet(path) for part, path in paths.items()}
    preliminary = (f"the jobs evaluated so far (`python -m analysis {FAST_PATH} --available`); `make {FAST_PATH}` "
                   f"writes the full page under results/{FAST_PATH}/.") if available else ""
    return list(paths.values()) + write_products(fast_path.outputs(tables, results_dir, size, preliminary), root,
                                                 figures_root)


def _refuse_to_drop_sections(before: pd.DataFrame, now: pd.DataFrame) -> None:
    """MissingRunsError when a page rebuilt from this store would lose a part the snapshot there
    holds whole (a clone whose store has only some of the committed jobs)."""
    complete = lambda sections: {row.section for row in sections.itertuples() if row.jobs and row.evaluated == row.jobs}  # noqa: E731
    lost = sorted(complete(before) - complete(now))
    if lost:
        raise loader.MissingRunsError(
            f"the store holds only part of what the page shows (whole in the snapshot, not in the store: "
            f"{', '.join(lost)}); rebuilding would drop it: load the committed runs first (`make import "
            f"PROFILE=released`), or look at the store's part with --available (written under results/partial/)")


def run_faithful(results_dir: Path, figures_dir: Path, size: str, rebuild: bool, available: bool = False) -> list[Path]:
    """The faithful arm's page, from its snapshot (built from the store when missing or asked for);
    available: the evaluations done so far, written apart under partial/."""
    from analysis import faithful
    from study.plan import FAITHFUL

    root = Path(results_dir) / (f"partial/{FAITHFUL}" if available else FAITHFUL)
    path = root / faithful.SNAPSHOT_FILES["eval"]
    if available or rebuild or not path.exists():
        loader.write_parquet_atomic(faithful.load(results_dir, size, available_only=available), path)
    preliminary = f"the evaluations done so far (`python -m analysis {FAITHFUL} --available`)" if available else ""
    products = faithful.outputs(pd.read_parquet(path), results_dir, size, preliminary)
    return [path] + write_products(products, root, Path(figures_dir) / root.relative_to(results_dir))


EDGE_PILOT = "partial/learned-edge-pilot"
"""where the full-strength adversary's pilot table goes (under the results folder): a choice, not a result"""
NOISE_FILES = {"eval": "noise_eval_episodes.parquet", "pushes": "noise_pushes_episodes.parquet"}
"""the noise-trained control's snapshots, beside the faithful arm's (results/faithful/)"""


def run_faithful_noise(results_dir: Path, figures_dir: Path, size: str, rebuild: bool, available: bool = False) -> list[Path]:
    """The noise-trained control's page (docs/method.md, section 15), from its snapshots (built from the store when
    missing or asked for) beside the faithful arm's committed ones, which it reads and never writes; available: the
    control's jobs done so far, apart under partial/faithful-noise/."""
    from analysis import faithful, noise, snapshot_pushes
    from study import plan

    arm = Path(results_dir) / plan.FAITHFUL
    root = Path(results_dir) / ("partial/faithful-noise" if available else plan.FAITHFUL)
    paths = {part: root / name for part, name in NOISE_FILES.items()}
    if available or rebuild or not all(path.exists() for path in paths.values()):
        evaluation = faithful.load(results_dir, size, available_only=available, part=plan.NOISE)
        try:
            pushed = snapshot_pushes.load(snapshot_pushes.NOISE_PUSHES, results_dir, size, available_only=available)
        except loader.MissingRunsError:
            if not available:
                raise
            pushed = pd.DataFrame(columns=snapshot_pushes.COLUMNS)  # a preliminary page before any pushes job
        loader.write_parquet_atomic(evaluation, paths["eval"])
        loader.write_parquet_atomic(pushed, paths["pushes"])
    for name in (faithful.SNAPSHOT_FILES["eval"], snapshot_pushes.SNAPSHOT):
        if not (arm / name).exists():
            raise FileNotFoundError(f"{arm / name} is missing: the faithful arm's snapshot the control is read beside "
                                    f"(`python -m analysis faithful` and `faithful-pushes` write it)")
    evaluation = pd.concat([pd.read_parquet(arm / faithful.SNAPSHOT_FILES["eval"]).assign(group="faithful"),
                            pd.read_parquet(paths["eval"]).assign(group="noise")], ignore_index=True)
    pushed = pd.concat([pd.read_parquet(arm / snapshot_pushes.SNAPSHOT), pd.read_parquet(paths["pushes"])],
                       ignore_index=True)
    planned = sum(job.stage == "train" and job.part == plan.NOISE for job in plan.faithful_jobs(Path(results_dir), size))
    figures_root = Path(figures_dir) / root.relative_to(results_dir)
    preliminary = ("the control's jobs done so far (`python -m analysis faithful-noise --available`); `make "
                   "faithful-noise` writes the full page under results/faithful/.") if available else ""
    named = (Path("paper_figures") / root.relative_to(results_dir)).as_posix()  # as make writes it, wherever it is
    products = noise.outputs(evaluation, pushed, planned, named, preliminary)
    return list(paths.values()) + write_products(products, root, figures_root)


def run_snapshot_page(module: str, command: str, beside: str | None = None):
    """The page runner of an experiment's agents under an attack at their snapshots (analysis.snapshot_pushes,
    snapshot_las, snapshot_learned: the module's PAGES[command]): from its snapshot (built from the store when
    missing or asked for); available: the jobs done so far, apart under partial/<command>/. With `beside` (the
    learned adversaries' page: its pushes page's command), that page's snapshot is read too and must exist (with
    available, the whole page's once it exists, else its preliminary one's)."""
    import importlib

    page_module = importlib.import_module(f"analysis.{module}")
    page = page_module.PAGES[command]

    def folder(results_dir: Path, name: str, available: bool) -> Path:
        return Path(results_dir) / (Path("partial") / name if available else Path(page.experiment))

    def run(results_dir: Path, figures_dir: Path, size: str, rebuild: bool, available: bool = False) -> list[Path]:
        besides = []
        if beside:
            from analysis import snapshot_pushes
            pushed = folder(results_dir, beside, False) / snapshot_pushes.SNAPSHOT
            if available and not pushed.exists():  # a preliminary look: the whole pushes page once it exists
                pushed = folder(results_dir, beside, True) / snapshot_pushes.SNAPSHOT
            if not pushed.exists():
                raise FileNotFoundError(f"{pushed} is missing: the learned adversaries are read beside the same agents' "
                                        f"pushes; run `python -m analysis {beside}{' --available' if available else ''}` first")
            besides.append(pd.read_parquet(pushed))
        apart = Path("partial") / command if available else Path(page.experiment)
        root = folder(results_dir, command, available)
        path = root / page_module.SNAPSHOT
        if available or rebuild or not path.exists():
            loader.write_parquet_atomic(page_module.load(page, results_dir, size, available_only=available), path)
        extras, extra_paths = {}, []
        for keyword, (name, load_extra) in getattr(page_module, "EXTRA_SNAPSHOTS", {}).items():
            extra = root / name
            if available or rebuild or not extra.exists():
                loader.write_parquet_atomic(load_extra(page, results_dir, size, available_only=available), extra)
            extras[keyword] = pd.read_parquet(extra)
            extra_paths.append(extra)
        preliminary = f"the jobs done so far (`python -m analysis {command} --available`)" if available else ""
        products = page_module.outputs(page, pd.read_parquet(path), *besides, (Path("paper_figures") / apart).as_posix(),
                                       preliminary, **extras)
        return [path, *extra_paths] + write_products(products, root, Path(figures_dir) / apart)

    return run


SNAPSHOT_PAGES = {"faithful-pushes": "snapshot_pushes", "released-pushes": "snapshot_pushes",
                  "faithful-las": "snapshot_las", "released-las": "snapshot_las",
                  "faithful-learned": "snapshot_learned", "released-learned": "snapshot_learned"}
"""the pages of an experiment's agents under an attack at their snapshots, and the module of each"""


def run_released(results_dir: Path, figures_dir: Path, size: str, rebuild: bool, available: bool = False) -> list[Path]:
    """The released experiment's outputs, from its snapshot (built from the store when missing or
    asked for); beside the study's nominal agents of the committed `paper` snapshot when it exists.

    available: only the jobs evaluated so far, always from the store, written apart under partial/."""
    from analysis import released

    root = Path(results_dir) / ("partial/released" if available else "released")
    figures_root = Path(figures_dir) / ("partial/released" if available else "released")
    paths = {part: root / name for part, name in released.SNAPSHOT_FILES.items()}
    if available or rebuild or not all(path.exists() for path in paths.values()):
        tables = released.load(results_dir, size, available_only=available)
        if not available and paths["sections"].exists():
            _refuse_to_drop_sections(pd.read_parquet(paths["sections"]), tables["sections"])
        for part, path in paths.items():
            loader.write_parquet_atomic(tables[part], path)
    tables = {part: pd.read_parquet(path) for part, path in paths.items()}
    study_snapshot = loader.snapshot_paths("paper", results_dir)["eval"]
    study_eval = pd.read_parquet(study_snapshot) if study_snapshot.exists() else None
    preliminary = "the jobs evaluated so far (`python -m analysis released --available`)" if available else ""
    products = released.outputs(tables, study_eval, preliminary, size)
    return list(paths.values()) + write_products(products, root, figures_root)


# --------------------------------------------------------------------------- rendering and writing


def write_products(products: dict[str, object], root: Path, figures_root: Path) -> list[Path]:
    """Tables (csv), pages (text) and figures (png and pdf) of an experiment, each rendered in memory
    first, then written atomically; returns the paths written."""
    files: dict[Path, bytes] = {}
    for name, product in products.items():
        if isinstance(product, pd.DataFrame):
            files[root / name] = csv_bytes(product)
        elif isinstance(product, str):
            files[root / name] = product.encode()
        else:
            for fmt in FIGURE_FORMATS:
                files[figures_root / f"{name}.{fmt}"] = render_figure(product, fmt)
    for path, data in files.items():
        write_bytes_atomic(path, data)
    return list(files)


def render_figure(fig, fmt: str) -> bytes:
    """The figure's bytes in one format, without timestamps or software versions."""
    from analysis.figures import style

    buffer = io.BytesIO()
    with style():
        fig.savefig(buffer, format=fmt, metadata=FIGURE_FORMATS[fmt])
    return buffer.getvalue()


def csv_bytes(frame: pd.DataFrame) -> bytes:
    return frame.to_csv(index=False, float_format="%.6g", lineterminator="\n").encode()


# --------------------------------------------------------------------------- products


class Outputs:
    """Computes the products of one command in memory; `files` maps each path to its bytes."""

    def __init__(self, profile: Profile, tables: dict, results_dir: Path, figures_dir: Path):
        self.profile = profile
        self.tables = tables
        self.results = Path(results_dir) / profile.name
        self.figures = Path(figures_dir) / profile.name
        self.files: dict[Path, bytes] = {}
        self._summary = None
        self._curves = None

    def summary(self) -> pd.DataFrame:
        from analysis import table

        if self._summary is None:
            self._summary = table.summary_table(self.tables["eval"])
        return self._summary

    def figure(self, name: str, fig) -> None:
        from matplotlib.figure import Figure

        assert isinstance(fig, Figure)
        for fmt in FIGURE_FORMATS:
            self.files[self.figures / f"{name}.{fmt}"] = render_figure(fig, fmt)

    def curves(self) -> dict:
        """The smoothed training curves (computed once: the convergence figure and table share them)."""
        from analysis import figures

        if self._curves is None:
            self._curves = figures.convergence_curves(self.tables["train"])
        return self._curves

    def convergence(self) -> None:
        from analysis import figures

        self.figure("convergence", figures.plot_convergence(self.curves()))

    def histograms(self) -> None:
        from analysis import figures
        from analysis.paper import PAPER_TABLE, PROJECTIONS

        eval_df = self.tables["eval"]
        bins = figures.histogram_bins(figures.histogram_values(eval_df))  # shared by both grids
        for projection in PROJECTIONS:
            paper = {(agent, env): value for (p, agent, env), value in PAPER_TABLE.items() if p == projection}
            self.figure(f"histograms-{projection}", figures.plot_histograms(eval_df, projection, bins=bins, paper=paper))

    def controls(self) -> None:
        from analysis import figures

        summary = self.summary()
        self.figure("controls", figures.plot_controls(summary[summary["section"] == "controls"], self.tables["eval"]))

    def table(self) -> None:
        from analysis import report, table

        eval_df = self.tables["eval"]
        summary = self.summary()
        tests = table.tests_table(eval_df)
        per_cell = eval_df.groupby(["kind", "seed", "environment"])["episode"].nunique()
        episodes = int(per_cell.iloc[0]) if per_cell.nunique() == 1 else None
        markdown = report.summary_markdown(summary, tests, self.profile.name, episodes_per_cell=episodes,
                                           mde=table.minimum_detectable_effects(eval_df),
                                           notes=table.budget_mismatches(eval_df))
        self.files[self.results / "summary.csv"] = csv_bytes(summary)
        self.files[self.results / "tests.csv"] = csv_bytes(tests)
        full_seeds = get_profile(self.profile.name).seeds
        if self.profile.seeds != full_seeds:
            markdown = (f"> Preliminary: seeds {list(self.profile.seeds)} of the profile's {list(full_seeds)} "
                        f"(`--seeds`); the full study's outputs are in `results/{self.profile.name}/`.\n\n"
                        + markdown)
        self.files[self.results / "summary.md"] = markdown.encode()
        self.files[self.results / "summary.tex"] = report.summary_latex(summary).encode()
        from analysis import figures, findings

        convergence = figures.convergence_table(self.curves())
        self.files[self.results / "convergence.csv"] = csv_bytes(convergence)
        self.files[self.results / "findings.md"] = findings.findings_markdown(
            summary, tests, convergence, self.profile.name).encode()


def run(command: str, profile: Profile, results_dir: Path, figures_dir: Path, rebuild: bool = False,
        store_dir: Path | None = None) -> list[Path]:
    """Compute every output of a command, then write them; returns the paths written.

    store_dir: the results folder whose store the runs come from (default: results_dir's)."""
    if command == "snapshot":
        loader.rebuild_snapshot(profile, results_dir, store_dir)
        return list(loader.snapshot_paths(profile.name, results_dir).values())
    tables = loader.load_tables(profile, results_dir, NEEDS[command], store_dir=store_dir, rebuild=rebuild)
    outputs = Outputs(profile, tables, results_dir, figures_dir)
    if command in ("convergence", "figures", "all"):
        outputs.convergence()
    if command in ("histograms", "figures", "all"):
        outputs.histograms()
    if command in ("controls", "figures", "all"):
        outputs.controls()
    if command in ("table", "all"):
        outputs.table()
    for path, data in outputs.files.items():
        write_bytes_atomic(path, data)
    return list(outputs.files)


def partial_view(profile: Profile, seeds: list[int], results_dir: Path, figures_dir: Path):
    """The profile restricted to some of its seeds, with output folders of its own (the runs still
    come from the store of results_dir)."""
    unknown = sorted(set(seeds) - set(profile.seeds))
    if unknown:
        raise ConfigError(f"seeds {unknown} are not seeds of profile {profile.name!r} ({list(profile.seeds)})")
    label = Path("partial") / ("seeds-" + "-".join(str(seed) for seed in sorted(set(seeds))))
    return (dataclasses.replace(profile, seeds=tuple(sorted(set(seeds)))), Path(results_dir) / label,
            Path(figures_dir) / label)


def run_sweep(profile: Profile, results_dir: Path, figures_dir: Path, rebuild: bool, store_dir: Path | None = None,
              preliminary: str = "") -> list[Path]:
    """The sweep's outputs from its snapshot (built from the store when missing or asked for).

    store_dir: where the receipts and the store are (default results_dir; a preliminary look writes apart).
    """
    from analysis import sweep

    snapshot = Path(results_dir) / profile.name / sweep.SNAPSHOT
    if rebuild or not snapshot.exists():
        loader.write_parquet_atomic(sweep.load(profile, store_dir or results_dir), snapshot)
    return [snapshot, *write_products(sweep.outputs(pd.read_parquet(snapshot), profile.name, preliminary),
                                       Path(results_dir) / profile.name, Path(figures_dir) / profile.name)]


def _page_folders(profile: Profile, results_dir: Path, figures_dir: Path, preliminary: Path | None) -> tuple[Path, Path]:
    """(tables folder, figures folder) of a page of the profile; a preliminary page's under `preliminary`."""
    apart = preliminary or Path()
    return Path(results_dir) / apart / profile.name, Path(figures_dir) / apart / profile.name


def _named_figures(profile: Profile, preliminary: Path | None) -> str:
    """The figures folder of a page as the page names it: under paper_figures/, as make writes it."""
    return (Path("paper_figures") / (preliminary or Path()) / profile.name).as_posix()


PUSHES_AVAILABLE = Path("partial") / "pushes-available"
"""where `analysis pushes --available` writes (under the results and the figures folders)"""


def run_pushes(profile: Profile, results_dir: Path, figures_dir: Path, rebuild: bool, available: bool = False) -> list[Path]:
    """The pushes' outputs from their snapshot (built from the store when missing or asked for) and the
    budget sweep's snapshot (its MAS, random and unattacked points), which must exist.

    available: the budgets whose jobs are all done, always from the store, written apart under
    PUSHES_AVAILABLE (a preliminary page, which says so)."""
    from analysis import pushes, sweep

    tables_dir, figures_out = _page_folders(profile, results_dir, figures_dir, PUSHES_AVAILABLE if available else None)
    snapshot = tables_dir / pushes.SNAPSHOT
    sweep_snapshot = Path(results_dir) / profile.name / sweep.SNAPSHOT
    if not sweep_snapshot.exists():
        raise FileNotFoundError(f"{sweep_snapshot} is missing: the pushes are read beside the budget sweep; "
                                f"run `make sweep PROFILE={profile.name}` first")
    if available or rebuild or not snapshot.exists():
        loader.write_parquet_atomic(pushes.load(profile, results_dir, available_only=available), snapshot)
    products = pushes.outputs(pd.read_parquet(snapshot), pd.read_parquet(sweep_snapshot), profile.name)
    return [snapshot, *write_products(products, tables_dir, figures_out)]


LEARNED_AVAILABLE = Path("partial") / "learned-available"
"""where `analysis learned --available` writes (under the results and the figures folders)"""


def run_learned(profile: Profile, results_dir: Path, figures_dir: Path, rebuild: bool, available: bool = False) -> list[Path]:
    """The learned adversaries' outputs from their snapshots (episodes and training curves, built from the
    store when missing or asked for), beside the pushes' and the budget sweep's snapshots, which must exist.
    available: the budgets whose jobs are all done, from the store, written apart under LEARNED_AVAILABLE."""
    from analysis import learned, pushes, sweep

    tables_dir, figures_out = _page_folders(profile, results_dir, figures_dir, LEARNED_AVAILABLE if available else None)
    episodes, curves = tables_dir / learned.SNAPSHOT, tables_dir / learned.CURVES
    needed = [Path(results_dir) / profile.name / sweep.SNAPSHOT, Path(results_dir) / profile.name / pushes.SNAPSHOT]
    for path in needed:
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing: the learned adversaries are read beside the budget sweep and "
                                    f"the fixed pushes; run `make sweep pushes PROFILE={profile.name}` first")
    if available or rebuild or not (episodes.exists() and curves.exists()):
        loader.write_parquet_atomic(learned.load(profile, results_dir, available_only=available), episodes)
        loader.write_parquet_atomic(learned.adversary_curves(profile, results_dir, available_only=available), curves)
    products = learned.outputs(pd.read_parquet(episodes), pd.read_parquet(curves), pd.read_parquet(needed[1]),
                               pd.read_parquet(needed[0]), profile.name, preliminary=available,
                               figures=_named_figures(profile, LEARNED_AVAILABLE if available else None))
    return [episodes, curves, *write_products(products, tables_dir, figures_out)]


LAS_AVAILABLE = Path("partial") / "las-available"
"""where `analysis las --available` writes (under the results and the figures folders)"""


def run_las(profile: Profile, results_dir: Path, figures_dir: Path, rebuild: bool, available: bool = False) -> list[Path]:
    """LAS's outputs from its snapshot (built from the store when missing or asked for) and the study's
    evaluation snapshot (unattacked and MAS at B = 1), which must exist; available: the budgets whose jobs
    are all done, always from the store, written apart under LAS_AVAILABLE (a preliminary page, which says so)."""
    from analysis import felt, las

    tables_dir, figures_out = _page_folders(profile, results_dir, figures_dir, LAS_AVAILABLE if available else None)
    snapshot = tables_dir / las.SNAPSHOT
    evaluation = Path(results_dir) / profile.name / loader.EVAL_FILE
    if not evaluation.exists():
        raise FileNotFoundError(f"{evaluation} is missing: LAS is read beside the study's evaluation; "
                                f"run `make snapshot PROFILE={profile.name}` first")
    felt_snapshot = tables_dir / felt.SNAPSHOT
    if available or rebuild or not snapshot.exists():
        loader.write_parquet_atomic(las.load(profile, results_dir, available_only=available), snapshot)
    if available or rebuild or not felt_snapshot.exists():
        loader.write_parquet_atomic(las_felt_cells(profile, results_dir), felt_snapshot)
    episodes = pd.read_parquet(snapshot)
    preliminary = ""
    if available:
        done = sorted(set(episodes["budget"]))
        preliminary = f"budgets {', '.join(f'{b:g}' for b in done)} of the plan's {', '.join(las.LAS_BUDGETS)}"
    products = las.outputs(episodes, pd.read_parquet(evaluation), profile.name, preliminary,
                           _named_figures(profile, LAS_AVAILABLE if available else None), pd.read_parquet(felt_snapshot))
    return [snapshot, felt_snapshot, *write_products(products, tables_dir, figures_out)]


def las_felt_cells(profile: Profile, results_dir: Path) -> pd.DataFrame:
    """analysis/felt.py's cells of a study profile from the store: the LAS jobs done, the study's evaluations
    (MAS at B = 1) and the box-aware LAS jobs done (docs/method.md, section 16)."""
    from analysis import felt
    from study import plan

    jobs = [job for job in (plan.las_jobs(profile.name, Path(results_dir))
                            + plan.study_jobs(profile.name, Path(results_dir), stages=("evaluate",))
                            + plan.las_box_jobs(profile.name, Path(results_dir))) if job.receipt.exists()]
    if not jobs:
        raise loader.MissingRunsError(f"no LAS or evaluation job of profile {profile.name!r} is done: nothing felt "
                                      f"to read (`make import PROFILE={profile.name}` loads the committed runs)")
    return felt.load(results_dir, jobs, lambda job, receipt: job.budget or 1.0)


def run_rollouts(profile: Profile, seed: int | None, env_seed: int, results_dir: Path, figures_dir: Path,
                 variant: str = "", learned_budget: float | None = None) -> list[Path]:
    """rollouts-l1.gif and rollouts-l2.gif of the profile's agents of one seed (and ablation arm), from the store;
    with `learned_budget`, rollouts-learned-<norm>-b<B>.gif: each agent under its own learned adversary of seed 0.

    A norm whose robust agent was not trained (an ablation arm without robust-l2) is left out, with a note.
    """
    from analysis.rollouts import rollout_gif
    from study import receipts, trained_agent

    seed = profile.seeds[0] if seed is None else seed
    agents = {}
    for kind in ("nominal", "robust-l1", "robust-l2"):
        name = agent_name(kind, seed, variant)
        path = Path(receipts.receipt(str(results_dir), profile.name, "train", name))
        if path.exists():  # the agent its training job made
            agents[kind] = trained_agent.load_agent(receipts.read_receipt(path)["run_id"], results_dir)
    norms = [norm for norm in ("l1", "l2") if f"robust-{norm}" in agents]
    if "nominal" not in agents or not norms:
        raise StoreError(f"profile {profile.name!r} has no receipts of a trained nominal and robust agent named "
                         f"{agent_name('<kind>', seed, variant)}; train them first")
    for norm in ("l1", "l2"):
        if norm not in norms:
            print(f"note: no robust-{norm} agent of seed {seed}: rollouts-{norm}.gif not made", file=sys.stderr)
    out_dir = Path(figures_dir) / profile.name / (variant or "")
    if learned_budget is not None:  # each agent under the adversary trained against it
        training_runs = {kind: receipts.read_receipt(Path(receipts.receipt(str(results_dir), profile.name, "train",
                                                                           agent_name(kind, seed))))["run_id"] for kind in agents}
        files = {}
        for norm in norms:
            adversaries = tuple(trained_agent.load_adversary(trained_agent.find_adversary(
                profile.name, training_runs[kind], f"learned0-{norm}", learned_budget, results_dir).info.run_id, results_dir)
                for kind in ("nominal", f"robust-{norm}"))
            files[out_dir / f"rollouts-learned-{norm}-b{learned_budget:g}.gif"] = rollout_gif(
                agents["nominal"], agents[f"robust-{norm}"], norm, env_seed=env_seed, adversaries=adversaries,
                budget=learned_budget)
    else:
        files = {out_dir / f"rollouts-{norm}.gif": rollout_gif(agents["nominal"], agents[f"robust-{norm}"], norm,
                                                              env_seed=env_seed) for norm in norms}
    for path, data in files.items():
        write_bytes_atomic(path, data)
    return list(files)


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "sweep":
            profile, results_dir, figures_dir, preliminary = get_profile(args.profile), args.results_dir, args.figures_dir, ""
            if args.seeds:
                full_seeds = list(profile.seeds)
                profile, results_dir, figures_dir = partial_view(profile, args.seeds, results_dir, figures_dir)
                # a preliminary look always reads the receipts as they are now
                preliminary = f"seeds {list(profile.seeds)} of the profile's {full_seeds} (`--seeds`)"
            for path in run_sweep(profile, results_dir, figures_dir, args.rebuild_snapshot or bool(args.seeds),
                                  store_dir=args.results_dir, preliminary=preliminary):
                print(path)
            return 0
        preliminary_runs = {"pushes": run_pushes, "learned": run_learned, "las": run_las}
        if args.command in preliminary_runs:
            for path in preliminary_runs[args.command](get_profile(args.profile), args.results_dir, args.figures_dir,
                                                       args.rebuild_snapshot, args.available):
                print(path)
            return 0
        if args.command == "rollouts":
            for path in run_rollouts(get_profile(args.profile), args.seed, args.env_seed, args.results_dir,
                                     args.figures_dir, args.variant, args.learned_budget):
                print(path)
            return 0
        if args.command == "edge-pilot":
            from analysis import edge

            root = Path(args.results_dir) / EDGE_PILOT
            pushes_episodes = pd.read_parquet(Path(args.results_dir) / edge.PROFILE / "pushes_episodes.parquet")
            for path in write_products(edge.outputs(edge.pilot_rows(args.results_dir), pushes_episodes), root, root):
                print(path)
            return 0
        experiment_pages = {"released": run_released, "faithful": run_faithful, "fast-path": run_fast_path,
                            "ablation": run_ablation, "faithful-noise": run_faithful_noise,
                            **{name: run_snapshot_page(module, name, name.replace("-learned", "-pushes")
                                                       if module == "snapshot_learned" else None)
                               for name, module in SNAPSHOT_PAGES.items()}}
        if args.command in experiment_pages:
            for path in experiment_pages[args.command](args.results_dir, args.figures_dir, args.size,
                                                       args.rebuild_snapshot, args.available):
                print(path)
            return 0
        profile, results_dir, figures_dir = get_profile(args.profile), args.results_dir, args.figures_dir
        if args.seeds:
            profile, results_dir, figures_dir = partial_view(profile, args.seeds, results_dir, figures_dir)
        written = run(args.command, profile, results_dir, figures_dir,
                      rebuild=getattr(args, "rebuild_snapshot", False), store_dir=args.results_dir)
    except (ConfigError, StoreError, ReceiptError, FileNotFoundError) as error:
        message = " ".join(str(error).split())  # one line, whatever the exception carried
        print(f"{parser.prog}: error: {message}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0
