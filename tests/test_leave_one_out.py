"""Choosing a setting with one fleece left out (woolview.eval.leave_one_out) and the
benchmark script that applies it to an eval run's markers.csv."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from woolview.eval.leave_one_out import by_fleece, leave_one_fleece_out, pooled_figures

ROOT = Path(__file__).resolve().parents[1]


def test_each_fleece_is_scored_with_the_choice_made_without_it():
    # "b" is better on every fleece but f2, where "a" is far better: without f2 the
    # choice is b, so f2 is scored with b; without any other fleece f2's margin makes it a
    errors = {
        "a": {"f0": np.full(10, 5.0), "f1": np.full(10, 5.0), "f2": np.full(10, 1.0)},
        "b": {"f0": np.full(10, 4.0), "f1": np.full(10, 4.0), "f2": np.full(10, 50.0)},
    }
    found = leave_one_fleece_out(errors, "mean")
    assert found.chosen == {"f0": "a", "f1": "a", "f2": "b"}
    held = np.concatenate([errors["a"]["f0"], errors["a"]["f1"], errors["b"]["f2"]])
    assert found.held_out == pooled_figures(held)
    # the held-out figure is worse than the best candidate's own, fitted, figure
    assert found.held_out["mean"] > min(c["mean"] for c in found.candidates.values())
    assert found.candidates["a"]["mean"] == pytest.approx(11 / 3)


def test_ties_fall_to_the_next_figure_then_to_the_order():
    same = {"f0": np.array([1.0, 2.0, 3.0]), "f1": np.array([1.0, 2.0, 3.0])}
    lower_median = {"f0": np.array([0.5, 1.0, 3.0]), "f1": np.array([0.5, 1.0, 3.0])}
    found = leave_one_fleece_out({"x": same, "y": lower_median, "z": same}, "p90")
    assert found.chosen == {"f0": "y", "f1": "y"}  # equal p90, lower median
    found = leave_one_fleece_out({"x": same, "z": same}, "p90")
    assert found.chosen == {"f0": "x", "f1": "x"}


def test_unscored_markers_are_left_out_and_bad_input_is_refused():
    errors = {"a": {"f0": np.array([1.0, np.nan]), "f1": np.array([2.0])}}
    found = leave_one_fleece_out(errors)
    assert found.held_out["n"] == 2 and found.held_out["median"] == 1.5
    with pytest.raises(ValueError, match="criterion"):
        leave_one_fleece_out(errors, "max")
    with pytest.raises(ValueError, match="no candidates"):
        leave_one_fleece_out({})
    with pytest.raises(ValueError, match="two fleeces"):
        leave_one_fleece_out({"a": {"f0": np.ones(3)}})
    with pytest.raises(ValueError, match="has fleeces"):
        leave_one_fleece_out({"a": errors["a"], "b": {"f0": np.ones(2)}})


def test_by_fleece_groups_pairs():
    got = by_fleece(["fleece00/00", "fleece01/02", "fleece00/01"], [1, 2, 3])
    assert list(got) == ["fleece00", "fleece01"]
    assert got["fleece00"].tolist() == [1.0, 3.0] and got["fleece01"].tolist() == [2.0]


def test_the_script_reads_an_eval_folder(tmp_path):
    rows = []
    for method, offset in (("sparse", 0.0), ("sparse:filter.k=5", -1.0)):
        for pair in ("fleece00/00", "fleece01/00", "fleece02/01"):
            for i in range(5):
                rows.append({"pair": pair, "method": method, "error_px": 10.0 + i + offset,
                             "moved": "True"})
            rows.append({"pair": pair, "method": method, "error_px": 99.0, "moved": "False"})
    with open(tmp_path / "markers.csv", "w", newline="") as f:
        w = csv.DictWriter(f, ["pair", "method", "error_px", "moved"])
        w.writeheader()
        w.writerows(rows)
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "lofo_choice.py"),
                          str(tmp_path)], capture_output=True, text=True, check=True).stdout
    assert "without fleece01: sparse:filter.k=5" in out
    assert "held out (15 moved markers): median 11.00" in out
    assert "on the unmarked photos" not in out  # no unmarked/ folder
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "lofo_choice.py"),
                          str(tmp_path), "--methods", "dense"], capture_output=True, text=True)
    assert bad.returncode != 0 and "no moved markers of dense" in bad.stderr
