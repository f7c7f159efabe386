"""RowStore: the run's per-frame rows kept as columns behave as the list of dicts."""

from __future__ import annotations

import math

import numpy as np

from framework.pipeline import summarise, write_rows
from framework.rows import RowStore


def test_rowstore_is_the_list_of_rows(tmp_path):
    rows = [{"frame": 0.0, "a": 1.0, "n": 2}, {"frame": 1.0, "b": math.nan},
            {"frame": 2.0, "a": 3.0, "name": "x", "c": np.float32(0.5)}]
    st = RowStore()
    for r in rows:
        st.append(r)
    assert len(st) == 3
    # each row has exactly its own keys (a missing key is not NaN)
    assert [set(r) for r in st] == [set(r) for r in rows]
    assert st[0] == {"frame": 0.0, "a": 1.0, "n": 2.0} and st[-1]["name"] == "x"
    assert math.isnan(st[1]["b"]) and "a" not in st[1]
    assert st[0:2][1]["frame"] == 1.0
    assert st.column("a") == [1.0, 3.0] and st.column("zz") == []
    num = [{k: v for k, v in r.items() if k != "name"} for r in rows]
    assert summarise(RowStore(num)) == summarise(num)
    write_rows(RowStore(rows), tmp_path / "a.csv")
    write_rows(rows, tmp_path / "b.csv")
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()
