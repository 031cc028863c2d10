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
