"""Extra exports (no Qt): SVG skirting line, correspondence tables, masks, one pair's
markers in the marker-export formats, and the dataset export."""

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from woolview.core.errors import Cancelled
from woolview.core.progress import CancelToken
from woolview.core.tables import MarkerTable, MatchRow, MatchTable
from woolview.core.types import Matches
from woolview import batch, outputs
from woolview.io import formats
from woolview.markers import MarkerCorrespondences
from woolview.markers import export as marker_export
from woolview.io.images import load_image
from woolview.markers.export import read_cvat, read_labelme, read_markers_csv

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"


def test_svg_round_trip(tmp_path):
    lines = [np.array([[0.0, 0.0], [10.5, 3.25], [20.0, 8.0]]), np.array([[5.0, 5.0], [6.0, 9.0]])]
    removed = np.zeros((30, 40), bool)
    removed[5:15, 10:25] = True
    path = formats.save_skirting_line_svg(tmp_path / "line.svg", lines, 40, 30, removed=removed,
                                          image_href="before.png")
    root = ET.parse(path).getroot()
    assert root.get("viewBox") == "0 0 40 30"
    ns = {"s": "http://www.w3.org/2000/svg"}
    assert root.find("s:path", ns).get("id") == "removed"
    assert root.find("s:image", ns).get("href") == "before.png"
    back = formats.read_skirting_line_svg(path)
    assert len(back) == 2 and np.allclose(back[0], lines[0])


def _table():
    t = MatchTable.from_matches(Matches([[1, 2], [3, 4]], [[1.5, 2.5], [3.5, 4.5]], [0.3, 0.4]),
                                kept=np.array([True, False]))
    t.append(MatchRow((9.0, 9.0), (10.0, 11.0)))
    return t


def test_matches_csv_and_json_round_trip(tmp_path):
    t = _table()
    res = np.array([0.5, np.nan, 1.25])
    csv_path = formats.save_matches_csv(tmp_path / "m.csv", t, residual=res)
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header == list(formats.MATCH_CSV_COLUMNS)
    back = formats.read_matches_csv(csv_path)
    assert np.allclose(back.after_xy, t.after_xy)
    assert list(back.layers()) == ["kept", "putative", "manual"]
    j = formats.save_matches_json(tmp_path / "m.json", t, pair="p", width=40, height=30,
                                  residual=res)
    doc = json.loads(j.read_text())
    assert doc["counts"]["manual"] == 1 and doc["rows"][1][-1] is None
    back = formats.read_matches_json(j)
    assert list(back.active) == [True, False, True]


def test_save_masks(tmp_path):
    m = np.zeros((20, 30), bool)
    m[2:8, 3:9] = True
    paths = outputs.save_masks(tmp_path, SimpleNamespace(removed=m, before_mask=~m,
                                                         after_mask=m))
    assert set(paths) == {"removed", "before_mask", "after_mask"}
    assert load_image(paths["removed"])[5, 5, 0] == 255


def test_export_pair_markers(tmp_path):
    mt = MarkerTable([[10, 20], [30, 40], [50, 60]], ["red", "blue", "green"],
                     [[12, 22], [55, 66], [70, 70]], ["red", "green", "white"], [0, -1, 1])
    files = marker_export.export_pair_markers(
        MarkerCorrespondences.from_table(mt), tmp_path, name="sample", before_image=SAMPLE / "before.png",
        after_image=SAMPLE / "after.png", before_markers=SAMPLE / "before_markers.png",
        after_markers=SAMPLE / "after_markers.png")
    rows = read_markers_csv(files["csv"][0])
    assert [r["removed"] for r in rows] == [False, True, False]
    assert rows[2]["after_x"] == pytest.approx(55)
    after_only = read_markers_csv(files["csv"][1])
    assert [r["colour"] for r in after_only] == ["white"]
    doc = json.loads(files["json"][0].read_text())
    assert doc["pairs"][0]["width"] == 1232
    lm = [read_labelme(p) for p in files["labelme"]]
    assert len(lm[0]["markers"]) == 3 and len(lm[1]["markers"]) == 3
    cvat = read_cvat(files["cvat"][0])
    assert [len(im["markers"]) for im in cvat["images"]] == [3, 3]


def _tiny_dataset(root: Path) -> Path:
    f = root / "fleece00"
    f.mkdir(parents=True)
    for src, dst in (("before", "00_00"), ("after", "00_02"), ("before_markers", "00_00_markers"),
                     ("after_markers", "00_02_markers")):
        shutil.copy(SAMPLE / f"{src}.png", f / f"{dst}.png")
    return root


def test_export_dataset(tmp_path):
    root = _tiny_dataset(tmp_path / "data")
    seen = []
    summary = batch.export_dataset(root, tmp_path / "out", "sparse",
                                     marker_formats=("csv", "cvat"),
                                     progress=lambda s, f: seen.append(s))
    assert summary["failed"] == [] and summary["registered"][0]["pair"] == "fleece00/00"
    folder = tmp_path / "out" / "fleece00" / "00"
    for name in ("registration.npz", "skirting_line.geojson", "skirting_line.svg", "overlay.png"):
        assert (folder / name).is_file()
    assert (tmp_path / "out" / "markers" / "markers.csv").is_file()
    assert summary["markers"]["n_exported"] == 1
    assert json.loads((tmp_path / "out" / "dataset_export.json").read_text())["n_pairs"] == 1
    assert any("register" in s for s in seen)


def test_export_dataset_cancel(tmp_path):
    root = _tiny_dataset(tmp_path / "data")
    token = CancelToken()
    token.cancel()
    with pytest.raises(Cancelled):
        batch.export_dataset(root, tmp_path / "out", cancel=token)
