"""Integration on the real photographs of ../shared/fleece_dataset (skipped when absent)."""

import numpy as np
import pytest

from woolview.core.config import preset
from woolview.eval import error_stats, sample_map
from woolview.io import discover_dataset
from woolview.markers import load_marker_truth
from woolview.pipeline import register

pytestmark = pytest.mark.dataset


@pytest.fixture(scope="module")
def runs(dataset_root):
    """Marker errors of rigid and sparse on every pair (each pair registered once per preset)."""
    out = []
    for dp in discover_dataset(dataset_root):
        pair = dp.load()
        gt = load_marker_truth(dp, clean=(pair.before, pair.after))
        kept = ~gt.removed
        b, a = gt.before_xy[kept], gt.after_xy[kept]
        row = {"name": dp.name, "shape": pair.shape, "disp": np.linalg.norm(a - b, axis=1)}
        for name in ("rigid", "sparse"):
            r = register(pair, preset(name))
            row[name] = np.linalg.norm(sample_map(r.map_x, r.map_y, b) - a, axis=1)
            row[name + "_result"] = (r.map_x.shape, r.map_x.dtype, bool(np.isnan(r.map_x[~r.before_mask]).all()),
                                     bool(np.isfinite(r.map_x[r.before_mask]).all()),
                                     int(r.inliers.sum()), bool(r.removed.any()))
        out.append(row)
    return out


def test_every_pair_registers_and_honours_the_contract(runs):
    assert len(runs) >= 14
    for row in runs:
        for name in ("rigid", "sparse"):
            shape, dtype, nan_outside, finite_inside, kept, _ = row[name + "_result"]
            assert shape == row["shape"] and dtype == np.float32, row["name"]
            assert nan_outside and finite_inside, row["name"]
            assert kept >= 50, (row["name"], name, kept)


def test_markers_are_found_and_matched(runs):
    for row in runs:
        assert 25 <= len(row["disp"]) <= 80, (row["name"], len(row["disp"]))


def test_sparse_beats_rigid_on_marker_error(runs):
    pooled = {}
    for name in ("rigid", "sparse"):
        err = np.concatenate([r[name] for r in runs])
        moved = np.concatenate([r[name][r["disp"] > 20] for r in runs])
        pooled[name] = (error_stats(err), error_stats(moved))
        s, m = pooled[name]
        print(f"{name}: all mean {s['mean']:.1f} median {s['median']:.1f} p90 {s['p90']:.1f} px; "
              f"moved (n={m['n']}) mean {m['mean']:.1f} median {m['median']:.1f} p90 {m['p90']:.1f} px")
    (ra, rm), (sa, sm) = pooled["rigid"], pooled["sparse"]
    assert sm["median"] < 0.5 * rm["median"]
    assert sm["mean"] < rm["mean"] and sm["p90"] < rm["p90"]
    assert sa["mean"] < ra["mean"]
    per_pair_better = sum(
        np.nanmedian(r["sparse"][r["disp"] > 20]) < np.nanmedian(r["rigid"][r["disp"] > 20])
        for r in runs if (r["disp"] > 20).sum() >= 5
    )
    assert per_pair_better >= 0.8 * sum((r["disp"] > 20).sum() >= 5 for r in runs)
