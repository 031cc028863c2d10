"""`python -m study bench --probe`: the machine's speed per core, in CPU time per call, and nothing else."""

import json

from study.bench import machine_probe
from study.cli import main


def test_the_probe_prints_cpu_microseconds_per_call_of_the_updates_two_operations(capsys, tmp_path):
    assert main(["bench", "--probe", "--results-dir", str(tmp_path)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert set(printed) == {"blas_64x128x128_us", "tanh_64x128_us"}
    assert all(value > 0 for value in printed.values())
    assert not (tmp_path / "bench.json").exists()  # it measures nothing else and writes nothing
    # a product of 64 x 128 x 128 multiply-adds costs more than a tanh over 64 x 128 on any machine here
    probe = machine_probe(calls=2000)
    assert probe["blas_64x128x128_us"] > probe["tanh_64x128_us"] > 0
