"""Tests of the marker ground-truth export (CSV, JSON, LabelMe, CVAT, overlays)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from woolview.io import discover_dataset, load_image, save_image
from woolview.markers import COLOURS
from woolview.markers.export import (
    AFTER_ONLY_COLUMNS,
    CSV_COLUMNS,
    FORMATS,
    MM_PER_PX,
    export_markers,
    read_cvat,
    read_labelme,
    read_markers_csv,
)
from woolview.synthetic import make_sample_pair

DATASET = Path(__file__).resolve().parents[1].parent / "shared" / "fleece_dataset"
SEED = 2
SIZE = (616, 257)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A tiny dataset (one synthetic pair and one fleece without marker images),
    exported in every format."""
    tmp = tmp_path_factory.mktemp("marker_export")
    sample = make_sample_pair(SEED, size=SIZE)
    data = tmp / "data"
    good = data / "fleece00"
    for stem, image in (("00_00", sample.before), ("00_00_markers", sample.before_markers),
                        ("00_02_markers", sample.after_markers), ("00_02", sample.after)):
        save_image(good / f"{stem}.png", image)
    bare = data / "fleece01"  # registration inputs only: no ground truth
    save_image(bare / "00_00.png", sample.before)
    save_image(bare / "00_02.png", sample.after)
    pairs = discover_dataset(data)
    calls: list[tuple[str, float]] = []
    out = tmp / "out"
    summary = export_markers(pairs, out, progress=lambda s, f: calls.append((s, f)))
    return {"sample": sample, "data": data, "out": out, "summary": summary, "calls": calls,
            "tmp": tmp}


def _by_id(markers: list[dict]) -> dict[int, dict]:
    return {m["id"]: m for m in markers}


def test_summary_and_files(exported):
    s, out = exported["summary"], exported["out"]
    assert s["n_pairs"] == 2 and s["n_exported"] == 1 and s["n_failed"] == 1
    assert s["failed"][0]["pair"] == "fleece01/00"
    assert "marker photo is missing" in s["failed"][0]["error"]
    assert s["n_markers"] == s["n_matched"] + s["n_removed"]
    assert s["n_markers"] > 5 and s["n_matched"] > 5
    assert set(s["files"]) == {*FORMATS, "overlays"}
    written = [p for paths in s["files"].values() for p in paths]
    assert all(Path(p).is_file() for p in written)
    assert {Path(p).relative_to(out).as_posix() for p in written} == {
        "markers.csv", "after_only.csv", "correspondences.json", "cvat_annotations.xml",
        "labelme/fleece00_00_00_markers.json", "labelme/fleece00_00_02_markers.json",
        "overlays/fleece00_00.png",
    }
    # nothing else (no temporary files) is left behind
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == \
        sorted(Path(p).relative_to(out).as_posix() for p in written)
    assert exported["calls"][-1] == ("markers", 1.0)
    assert all(0.0 <= f <= 1.0 for _, f in exported["calls"])


def test_csv_round_trip(exported):
    s, out = exported["summary"], exported["out"]
    rows = read_markers_csv(out / "markers.csv")
    header = (out / "markers.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == CSV_COLUMNS
    assert len(rows) == s["n_markers"]
    assert [r["marker_id"] for r in rows] == list(range(len(rows)))
    assert all(r["pair"] == "fleece00/00" for r in rows)
    removed = [r for r in rows if r["removed"]]
    kept = [r for r in rows if not r["removed"]]
    assert len(removed) == s["n_removed"] and len(kept) == s["n_matched"]
    for r in removed:
        assert r["after_x"] is None and r["after_y"] is None
        assert r["displacement_px"] is None and r["after_confidence"] is None
        assert r["after_colour"] == ""
    for r in kept:
        d = np.hypot(r["after_x"] - r["before_x"], r["after_y"] - r["before_y"])
        assert r["displacement_px"] == pytest.approx(d, abs=2e-3)
        assert 0 <= r["before_confidence"] <= 1 and 0 <= r["after_confidence"] <= 1
    raw = (out / "markers.csv").read_text().splitlines()[1:]
    assert all(",,," in line for line, r in zip(raw, rows) if r["removed"])

    extra = read_markers_csv(out / "after_only.csv")
    header = (out / "after_only.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == AFTER_ONLY_COLUMNS
    assert len(extra) == s["n_after_only"]
    assert [r["marker_id"] for r in extra] == list(range(len(rows), len(rows) + len(extra)))


def test_positions_match_synthetic_truth(exported):
    truth = exported["sample"].markers
    rows = read_markers_csv(exported["out"] / "markers.csv")
    bxy = np.array([[r["before_x"], r["before_y"]] for r in rows])
    dist, idx = cKDTree(truth.before_xy).query(bxy)
    assert dist.max() < 1.0
    assert [r["colour"] for r in rows] == list(truth.colour[idx])
    kept = [r for r in rows if not r["removed"]]
    axy = np.array([[r["after_x"], r["after_y"]] for r in kept])
    visible = truth.after_xy[~truth.removed]
    dist, _ = cKDTree(visible).query(axy)
    assert dist.max() < 1.0


def test_json_document(exported):
    s, out = exported["summary"], exported["out"]
    text = (out / "correspondences.json").read_text()

    def no_nan(name: str) -> None:
        raise AssertionError(f"non-standard JSON constant {name}")

    doc = json.loads(text, parse_constant=no_nan)
    assert doc["schema"] == 1 and doc["units"] == "px" and doc["mm_per_px"] == MM_PER_PX
    assert str(exported["tmp"]) not in text  # no machine paths
    assert not Path(doc["dataset_root"]).is_absolute()
    assert (out / doc["dataset_root"]).resolve() == exported["data"].resolve()
    (pair,) = doc["pairs"]
    assert pair["pair"] == "fleece00/00"
    assert pair["before_image"] == "fleece00/00_00.png"
    assert pair["after_image"] == "fleece00/00_02.png"
    assert pair["before_markers_image"] == "fleece00/00_00_markers.png"
    assert pair["after_markers_image"] == "fleece00/00_02_markers.png"
    assert (pair["width"], pair["height"]) == SIZE
    assert len(pair["markers"]) == s["n_markers"]
    assert len(pair["after_only"]) == s["n_after_only"]
    rows = _by_id([{**r, "id": r["marker_id"]} for r in read_markers_csv(out / "markers.csv")])
    for m in pair["markers"]:
        r = rows[m["id"]]
        assert m["colour"] == r["colour"] and m["removed"] == r["removed"]
        assert m["before"] == pytest.approx([r["before_x"], r["before_y"]], abs=1e-3)
        if m["removed"]:
            assert m["after"] is None and m["displacement_px"] is None
        else:
            assert m["after"] == pytest.approx([r["after_x"], r["after_y"]], abs=1e-3)


def test_labelme_round_trip(exported):
    s, out = exported["summary"], exported["out"]
    before_path = out / "labelme" / "fleece00_00_00_markers.json"
    after_path = out / "labelme" / "fleece00_00_02_markers.json"
    raw = json.loads(before_path.read_text())
    assert set(raw) == {"version", "flags", "shapes", "imagePath", "imageData",
                        "imageHeight", "imageWidth"}
    assert raw["version"].startswith("5.") and raw["flags"] == {} and raw["imageData"] is None
    for shape in raw["shapes"]:
        assert shape["shape_type"] == "point" and shape["flags"] == {}
        assert len(shape["points"]) == 1 and len(shape["points"][0]) == 2
        assert isinstance(shape["group_id"], int) and shape["label"] in COLOURS

    before, after = read_labelme(before_path), read_labelme(after_path)
    for doc, image in ((before, "00_00_markers.png"), (after, "00_02_markers.png")):
        assert (doc["width"], doc["height"]) == SIZE
        assert not Path(doc["image_path"]).is_absolute()
        assert (before_path.parent / doc["image_path"]).resolve() == \
            (exported["data"] / "fleece00" / image).resolve()
    assert len(before["markers"]) == s["n_markers"]
    assert len(after["markers"]) == s["n_matched"] + s["n_after_only"]

    rows = read_markers_csv(out / "markers.csv")
    b, a = _by_id(before["markers"]), _by_id(after["markers"])
    assert len(b) == len(before["markers"]) and len(a) == len(after["markers"])  # unique ids
    matched = {r["marker_id"] for r in rows if not r["removed"]}
    assert matched <= set(b) and matched <= set(a)
    assert not ({r["marker_id"] for r in rows if r["removed"]} & set(a))
    for r in rows:
        m = b[r["marker_id"]]
        assert (m["x"], m["y"]) == pytest.approx((r["before_x"], r["before_y"]), abs=1e-3)
        assert m["status"] == ("removed" if r["removed"] else "matched")
        if not r["removed"]:
            n = a[r["marker_id"]]
            assert (n["x"], n["y"]) == pytest.approx((r["after_x"], r["after_y"]), abs=1e-3)
    assert sum(m["status"] == "after_only" for m in after["markers"]) == s["n_after_only"]


def test_cvat_round_trip(exported):
    s, out = exported["summary"], exported["out"]
    path = out / "cvat_annotations.xml"
    root = ET.parse(path).getroot()
    assert root.tag == "annotations" and root.findtext("version") == "1.1"
    assert root.find("meta/task/labels") is not None

    doc = read_cvat(path)
    assert doc["version"] == "1.1"
    assert set(COLOURS) <= set(doc["labels"])
    before, after = doc["images"]
    assert [before["id"], after["id"]] == [0, 1]
    assert before["name"] == "fleece00/00_00_markers.png"
    assert after["name"] == "fleece00/00_02_markers.png"
    assert (before["width"], before["height"]) == SIZE
    assert len(before["markers"]) == s["n_markers"]
    assert len(after["markers"]) == s["n_matched"] + s["n_after_only"]
    for el in root.iter("points"):
        assert el.get("source") == "auto" and el.get("occluded") == "0"
        assert el.get("z_order") == "0" and el.get("label") in doc["labels"]

    rows = read_markers_csv(out / "markers.csv")
    lm_after = _by_id(read_labelme(out / "labelme" / "fleece00_00_02_markers.json")["markers"])
    b, a = _by_id(before["markers"]), _by_id(after["markers"])
    assert set(a) == set(lm_after)  # the same ids as LabelMe
    for r in rows:
        m = b[r["marker_id"]]
        assert (m["x"], m["y"]) == pytest.approx((r["before_x"], r["before_y"]), abs=0.01)
        assert m["attributes"]["status"] == ("removed" if r["removed"] else "matched")
        assert m["attributes"]["pair"] == "fleece00/00"
        if r["removed"]:
            assert r["marker_id"] not in a
        else:
            n = a[r["marker_id"]]
            assert (n["x"], n["y"]) == pytest.approx((r["after_x"], r["after_y"]), abs=0.01)


def test_overlay(exported):
    (path,) = exported["summary"]["files"]["overlays"]
    image = load_image(path)
    assert image.shape[1] <= 1600 and image.shape[0] >= SIZE[1]
    assert image.std() > 5


def test_formats_subset_and_errors(exported, tmp_path):
    pairs = [p for p in discover_dataset(exported["data"]) if p.fleece == "fleece00"]
    s = export_markers(pairs, tmp_path, formats=("csv",), overlays=False)
    assert set(s["files"]) == {"csv"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["after_only.csv", "markers.csv"]
    assert len(read_markers_csv(tmp_path / "markers.csv")) == exported["summary"]["n_markers"]
    with pytest.raises(ValueError, match="unknown"):
        export_markers(pairs, tmp_path / "x", formats=("yolo",))


def test_no_pairs_writes_empty_files(tmp_path):
    s = export_markers([], tmp_path, overlays=False)
    assert s["n_pairs"] == 0 and s["n_markers"] == 0
    assert read_markers_csv(tmp_path / "markers.csv") == []
    assert json.loads((tmp_path / "correspondences.json").read_text())["pairs"] == []
    assert read_cvat(tmp_path / "cvat_annotations.xml")["images"] == []


@pytest.mark.dataset
def test_real_pair_export(tmp_path):
    if not DATASET.is_dir():
        pytest.skip("../shared/fleece_dataset is not present")
    pairs = [p for p in discover_dataset(DATASET) if p.name == "fleece00/00"]
    assert pairs, "the shared dataset is present but fleece00/00 was not discovered"
    s = export_markers(pairs, tmp_path)
    assert s["n_exported"] == 1 and s["n_failed"] == 0
    assert s["n_markers"] > 10 and s["n_matched"] > 10
    rows = read_markers_csv(tmp_path / "markers.csv")
    assert len(rows) == s["n_markers"]
    doc = json.loads((tmp_path / "correspondences.json").read_text())
    (pair,) = doc["pairs"]
    assert pair["before_markers_image"] == "fleece00/00_00_markers.png"
    assert (pair["width"], pair["height"]) == (2464, 1028)
    lm_path = tmp_path / "labelme" / "fleece00_00_00_markers.json"
    lm = read_labelme(lm_path)
    assert len(lm["markers"]) == s["n_markers"]
    assert (lm_path.parent / lm["image_path"]).resolve() == \
        (DATASET / "fleece00" / "00_00_markers.png").resolve()
    cvat = read_cvat(tmp_path / "cvat_annotations.xml")
    assert [len(im["markers"]) for im in cvat["images"]] == \
        [s["n_markers"], s["n_matched"] + s["n_after_only"]]
    (overlay,) = s["files"]["overlays"]
    assert load_image(overlay).shape[1] <= 1600
    # the rig's photos move against their marker twins: the unmarked positions differ,
    # by a few px, for nearly every marker
    moved = [r for r in rows if r["before_x_unmarked"] is not None]
    assert len(moved) >= 0.9 * len(rows)
    shift = [np.hypot(r["before_x_unmarked"] - r["before_x"],
                      r["before_y_unmarked"] - r["before_y"]) for r in moved]
    assert 0.5 < np.median(shift) < 8


def test_cancel_stops_the_export(exported, tmp_path):
    """A cancel is not a failed pair: it stops the export and writes no tables."""
    from woolview.core.errors import Cancelled
    from woolview.core.progress import CancelToken

    token = CancelToken()
    token.cancel()
    with pytest.raises(Cancelled):
        export_markers(discover_dataset(exported["data"]), tmp_path / "x", cancel=token)
    assert not (tmp_path / "x" / "markers.csv").exists()


def test_positions_on_the_unmarked_photos(exported):
    """The generated marker photos are their unmarked photos with pins painted on: the
    positions moved onto the unmarked photos stay put; a removed marker has no after one;
    a fleece without marker photos exports nothing."""
    rows = read_markers_csv(exported["out"] / "markers.csv")
    assert rows
    for r in rows:
        assert r["before_x_unmarked"] is not None
        assert abs(r["before_x_unmarked"] - r["before_x"]) < 0.6
        assert abs(r["before_y_unmarked"] - r["before_y"]) < 0.6
        if r["removed"]:
            assert r["after_x_unmarked"] is None
        else:
            assert abs(r["after_x_unmarked"] - r["after_x"]) < 0.6
    doc = json.loads((exported["out"] / "correspondences.json").read_text())
    m = doc["pairs"][0]["markers"][0]
    assert m["before_unmarked"] == pytest.approx(m["before"], abs=0.6)

