"""Seed statistics: the aggregate of per-seed runs, with the solve statuses counted."""

import numpy as np
import pytest

from jaxmpc.experiments.paper import run_task
from jaxmpc.experiments.seeds import PROVEN, seed_statistics, statistics_table_rows, summarize


def test_summarize_matches_numpy():
    v = [3.0, 1.0, 4.0, 1.5]
    s = summarize(v)
    assert s == pytest.approx(
        {"mean": np.mean(v), "std": np.std(v, ddof=1), "min": 1.0, "max": 4.0}, rel=1e-15
    )
    assert summarize([2.0])["std"] == 0.0


def test_seed_statistics_aggregate_the_single_runs():
    loops = {}
    rows = seed_statistics("reaching", ("smooth",), seeds=3, steps=9, loops=loops)
    (row,) = rows
    singles = [
        run_task("reaching", ("smooth",), steps=9, seed=s, repeats=1, loops=loops)[0][0].metrics
        for s in range(3)
    ]
    assert len(loops) == 1  # one compiled loop served all six runs
    for key in ("accumulated_cost", "final_position_error", "tracking_rmse"):
        values = [m[key] for m in singles]
        assert row[key]["mean"] == pytest.approx(np.mean(values), rel=1e-12)
        assert row[key]["min"] == pytest.approx(min(values), rel=1e-12)
        assert row[key]["max"] == pytest.approx(max(values), rel=1e-12)
    assert len({m["accumulated_cost"] for m in singles}) == 3  # the seeds differ
    assert row["solves"] == sum(m["solves"] for m in singles) == 9
    assert sum(row["statuses"].values()) == row["solves"]
    # The arm declares its exact angle rows: every smooth solve's tube is the proven one.
    assert row["tube"] == PROVEN == "proven given linear_rows, eta_w"
    (flat,) = statistics_table_rows(rows)
    assert flat["controller"] == "smooth" and "+-" in flat["accumulated_cost"]
