"""The long-tail statistic (markers moved > 150 px) and the per-pair regression table."""

import numpy as np
import pytest

from woolview.eval.markers_error import FAR_MOVED_PX, MarkerErrors, summarise
from woolview.eval.runner import (
    CSV_FIELDS,
    WORSE_PX,
    Evaluation,
    PairRun,
    per_pair_markdown,
    results_csv,
    summary_markdown,
)


def _run(pair, method, errors, displacement):
    n = len(errors)
    xy = np.column_stack([np.arange(n, dtype=float), np.zeros(n)])
    me = MarkerErrors(xy, xy, xy, np.asarray(errors, float), np.asarray(displacement, float),
                      np.zeros(0, bool), np.zeros(0, bool))
    return PairRun(pair, method, True, 1.0, markers=me)


def test_far_moved_markers_are_summarised_apart():
    me = _run("f/00", "m", [1.0, 5.0, 30.0, 50.0], [2.0, 40.0, 160.0, 400.0]).markers
    assert me.far_moved.tolist() == [False, False, True, True]
    s = summarise([me])
    assert s["moved_n"] == 3 and s["far_n"] == 2
    assert s["far_median_px"] == pytest.approx(40.0)
    assert s["far_p90_px"] == pytest.approx(48.0)
    assert s["far_median_mm"] == pytest.approx(0.54 * 40.0)
    assert FAR_MOVED_PX == 150.0
    assert {"far_n", "far_median_px", "far_p90_px"} <= set(CSV_FIELDS)


def test_per_pair_table_flags_pairs_worse_than_the_reference():
    runs = [
        _run("f/00", "ref", [4.0, 6.0], [30.0, 30.0]),
        _run("f/00", "new", [8.0, 10.0], [30.0, 30.0]),   # moved median 5 -> 9: flagged
        _run("f/01", "ref", [10.0], [200.0]),
        _run("f/01", "new", [11.0], [200.0]),             # +1: within WORSE_PX
    ]
    ev = Evaluation(["ref", "new"], runs, {}, {})
    lines = per_pair_markdown(ev)
    row0 = next(ln for ln in lines if ln.startswith("| f/00"))
    row1 = next(ln for ln in lines if ln.startswith("| f/01"))
    assert "9.0 (+4.0) (!)" in row0 and "(!)" not in row1
    verdict = next(ln for ln in lines if ln.startswith("new against ref"))
    assert "+4.0 px (f/00)" in verdict and verdict.endswith(f"{WORSE_PX:.0f} px worse: f/00.")
    md = summary_markdown(ev)
    assert "| moved > 150 px | their median px |" in md
    assert "| new | 2 (0) |" in md
    header, first = results_csv(ev).splitlines()[:2]
    assert "far_median_px" in header.split(",")


def test_shortfall_splits_errors_along_and_across_the_true_displacement():
    from woolview.eval.markers_error import shortfall
    from woolview.eval.runner import shortfall_markdown

    b = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    a = np.array([[100.0, 0.0], [0.0, 50.0], [40.0, 0.0], [5.0, 0.0]])
    # 40 px short; 20 px short and 5 across; 3 px sideways; not moved (left out)
    p = np.array([[60.0, 0.0], [5.0, 30.0], [40.0, 3.0], [0.0, 0.0]])
    err = np.linalg.norm(p - a, axis=1)
    me = MarkerErrors(b, a, p, err, np.linalg.norm(a - b, axis=1), np.zeros(0, bool),
                      np.zeros(0, bool))
    s = shortfall([me])
    assert s["n"] == 3 and s["miss_n"] == 2
    assert s["along_median_px"] == pytest.approx(-20.0)
    assert s["across_median_px"] == pytest.approx(3.0)
    assert s["reach_median"] == pytest.approx(0.6)  # 0.6, 0.6, 1.0
    assert s["miss_along_median_px"] == pytest.approx(-30.0)
    assert s["miss_short_fraction"] == 1.0
    none = shortfall([])
    assert none["n"] == 0 and np.isnan(none["miss_short_fraction"])
    ev = Evaluation(["m"], [PairRun("f/00", "m", True, 1.0, markers=me)], {}, {})
    md = "\n".join(shortfall_markdown(ev))
    assert "| m | 3 | -20.0 | 3.0 | 0.60 | 2 | -30.0 |" in md and "| 100% |" in md
    assert "Where the moved markers' errors point" in summary_markdown(ev)
