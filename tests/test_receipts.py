"""Receipts: their paths, and reading one refuses what is not a receipt, naming the file and the key."""

from pathlib import Path

import pytest

from study import receipts
from study.receipts import ReceiptError, read_receipt

ROOT = Path(__file__).resolve().parent.parent


def test_paths_of_a_training_an_evaluation_a_sweep_cell_and_a_best_snapshot():
    assert receipts.receipt("r", "paper", "train", "nominal-seed0") == "r/paper/receipts/train/nominal-seed0.json"
    assert receipts.sweep_cell("robust-l1-seed3", "0.5") == receipts.sweep_cell("robust-l1-seed3", 0.5) == "robust-l1-seed3/b0.5"
    assert receipts.sweep_cell("nominal-seed0", 2.0) == "nominal-seed0/b2"
    assert (receipts.receipt_path(Path("r"), "released", "evaluate", receipts.best_snapshot("finetune/nominal-seed1"))
            == Path("r/released/receipts/evaluate/finetune/nominal-seed1/best.json"))


@pytest.mark.parametrize("text, said", [
    (None, "cannot read receipt"),
    ("{not json", "cannot read receipt"),
    ("[1, 2]", "not a JSON object"),
    ('{"run_id": "abc", "stage": "train"}', "lacks run_name, profile"),
    ('{"stage": "evaluate", "profile": "paper", "run_name": "nominal-seed0"}', "lacks training_run_id, environments"),
])
def test_a_broken_receipt_is_refused_naming_the_file_and_what_is_wrong(tmp_path, text, said):
    path = tmp_path / "receipt.json"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ReceiptError, match=said) as error:
        read_receipt(path)
    assert str(path) in str(error.value)


def test_every_committed_receipt_reads():
    paths = sorted(ROOT.glob("results/*/exported-runs/receipts/**/*.json"))
    assert len(paths) > 300
    for path in paths:
        receipt = read_receipt(path)
        assert receipt["stage"] in receipts.STAGES, path


def _evaluation(training_run: str, cells: dict[str, str], seconds: float, **extra) -> dict:
    return {"stage": "evaluate", "profile": "paper", "run_name": "nominal-seed0", "training_run_id": training_run,
            "seconds": seconds, "config_hashes": {cell: f"hash-{run}" for cell, run in cells.items()},
            "environments": {cell: {"run_id": run, "mean_return": 1.0, "episodes": 100} for cell, run in cells.items()},
            **extra}


def test_an_evaluation_of_some_environments_keeps_the_other_cells_of_the_same_training_run():
    earlier = _evaluation("t1", {"nominal": "a", "mas-l1": "b", "mas-l2": "c"}, 300.0)
    again = _evaluation("t1", {"nominal": "d"}, 100.0)
    merged = receipts.merge_evaluation(earlier, again)
    assert {cell: entry["run_id"] for cell, entry in merged["environments"].items()} == {
        "nominal": "d", "mas-l1": "b", "mas-l2": "c"}
    assert merged["config_hashes"] == {"nominal": "hash-d", "mas-l1": "hash-b", "mas-l2": "hash-c"}
    assert merged["seconds"] == 400.0 and earlier["environments"]["nominal"]["run_id"] == "a"  # earlier untouched
    # another training run, or the other snapshot of the same one: the new receipt alone
    assert receipts.merge_evaluation(earlier, _evaluation("t2", {"nominal": "d"}, 1.0))["environments"].keys() == {"nominal"}
    best = _evaluation("t1", {"nominal": "d"}, 1.0, snapshot="best")
    assert receipts.merge_evaluation(earlier, best) == best
    assert receipts.merge_evaluation(None, again) == again
    whole = _evaluation("t1", {"nominal": "e", "mas-l1": "f", "mas-l2": "g"}, 250.0)  # the job rerun: its own time
    assert receipts.merge_evaluation(earlier, whole) == whole
