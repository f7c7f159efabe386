"""Sweep aggregation over a Hydra multirun layout."""

import csv
import json

import pytest

from framework.aggregate import main
from framework.errors import DataError


def make_sweep(root, values):
    for n, k in enumerate(values):
        run = root / str(n)
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(f"- segmentation.k={k}\n- pose=none\n")
        (run / "metrics.json").write_text(json.dumps(
            {"frames": 4.0, "segmentation.voxel_accuracy": 0.9 + 0.01 * n,
             "time_ms.segmentation": 2.0 + n}))


def test_aggregate_writes_csv_and_plot(tmp_path, capsys):
    make_sweep(tmp_path, [0.1, 1, 10, 100, 1000])
    assert main([str(tmp_path)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "aggregate.csv")))
    assert len(rows) == 5
    assert [float(r["segmentation.k"]) for r in rows] == [0.1, 1, 10, 100, 1000]
    assert float(rows[4]["segmentation.voxel_accuracy"]) == pytest.approx(0.94)
    png = tmp_path / "segmentation.voxel_accuracy_vs_segmentation.k.png"
    assert png.is_file() and png.stat().st_size > 1000


def test_aggregate_errors(tmp_path):
    with pytest.raises(DataError, match="no metrics.json"):
        main([str(tmp_path)])
    make_sweep(tmp_path, [1, 2])
    with pytest.raises(DataError, match="parameter 'nope'"):
        main([str(tmp_path), "--param", "nope"])
