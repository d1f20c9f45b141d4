"""Project files (no Qt): round trip, migrations, corrupt files, missing images; the
app's autosave and recovery and recent projects (woolview.app.state)."""

import json
import os
import time

import numpy as np
import pytest

from woolview import project as pj
from woolview.app import state
from woolview.core.config import preset
from woolview.core.errors import ImageLoadError
from woolview.core.tables import MarkerTable, MatchRow, MatchTable
from woolview.core.types import Matches
from woolview.io.dataset import dataset_pair_for
from woolview.markers import MarkerCorrespondences
from woolview.project import Project, ProjectError


@pytest.fixture(autouse=True)
def _state_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("WOOLVIEW_STATE_DIR", str(tmp_path / "state"))


def _images(folder):
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("before.png", "after.png"):
        (folder / name).write_bytes(b"not read by the project module")
    return folder / "before.png", folder / "after.png"


def _table():
    m = Matches([[10, 20], [30, 40], [50, 60]], [[11, 21], [33, 44], [55, 66]], [0.5, 0.6, 0.7])
    t = MatchTable.from_matches(m, kept=np.array([True, False, True]))
    t.append(MatchRow((70.0, 80.0), (71.5, 82.25)))
    t.active[2] = False
    t.edited[0] = True
    return t


def _markers():
    return MarkerTable([[1, 2], [3, 4], [5, 6]], ["red", "blue", "green"],
                       [[1.5, 2.5], [5.5, 6.5]], ["red", "green"], [0, -1, 1])


def test_match_table_layers_and_handles():
    t = _table()
    assert list(t.layers()) == ["kept", "putative", "kept", "manual"]
    assert t.layer_counts() == {"putative": 1, "kept": 2, "dense": 0, "physics": 0, "manual": 1}
    assert list(t.handle_index()) == [0, 3]
    h = t.handles()
    assert list(h.origin) == ["sparse", "manual"]
    row = t.remove(1)
    assert len(t) == 3 and row.origin == "sparse" and not row.kept
    t.insert(1, row)
    assert list(t.layers()) == ["kept", "putative", "kept", "manual"]
    t.set_position(3, "after", (1.0, 2.0))
    assert t.position(3, "after") == (1.0, 2.0)


def test_carry_edits_keeps_manual_and_deactivations():
    old = _table()
    old.active[0] = False  # user switched off a kept sparse match
    fresh = MatchTable.from_matches(
        Matches(old.before_xy[:3], old.after_xy[:3], old.score[:3]),
        kept=np.array([True, True, True]))
    out = fresh.carry_edits(old)
    assert len(out) == 4
    assert out.origin[-1] == "manual"
    assert not out.active[0] and out.active[1]


def test_marker_table_edits_keep_pairing_consistent():
    mt = _markers()
    xy, colour, partner = mt.remove("after", 0)
    assert partner == 0 and list(mt.pair) == [-1, -1, 0]
    mt.insert("after", 0, xy, colour, partner)
    assert list(mt.pair) == [0, -1, 1]
    mt.set_pair(1, 1)  # steal after marker 1 from before marker 2
    assert list(mt.pair) == [0, 1, -1]
    corr = MarkerCorrespondences.from_table(mt)
    assert list(corr.removed) == [False, False, True]
    assert np.allclose(corr.after_xy[1], [5.5, 6.5])
    back = corr.to_table()
    assert list(back.pair) == [0, 1, -1]


def test_round_trip(tmp_path):
    before, after = _images(tmp_path / "images")
    p = Project(before, after, name="pair", config=preset("sparse", deform__mesh_spacing=24),
                matches=_table(), markers=_markers(), summary={"counts": {"removed_px": 12},
                                                               "nan": float("nan")},
                ui={"blend": 0.5})
    path = pj.save_project(tmp_path / "proj" / "session", p)
    assert path.name == "session.woolview"
    doc = json.loads(path.read_text())
    assert doc["schema"] == pj.SCHEMA
    assert doc["images"]["before"]["path"] == "../images/before.png"
    back = pj.load_project(path)
    assert back.before == before and back.config.deform.mesh_spacing == 24
    assert np.allclose(back.matches.after_xy, p.matches.after_xy)
    assert list(back.matches.origin) == list(p.matches.origin)
    assert list(back.matches.active) == list(p.matches.active)
    assert list(back.matches.edited) == list(p.matches.edited)
    assert list(back.markers.pair) == [0, -1, 1]
    assert back.summary["nan"] is None and back.ui == {"blend": 0.5}


def test_project_moves_with_its_images(tmp_path):
    before, after = _images(tmp_path / "a")
    assert pj.save_project(tmp_path / "a" / "p.woolview", Project(before, after)).is_file()
    moved = tmp_path / "b"
    (tmp_path / "a").rename(moved)
    back = pj.load_project(moved / "p.woolview")
    assert back.before == moved / "before.png"


def test_corrupt_and_foreign_files(tmp_path):
    bad = tmp_path / "bad.woolview"
    bad.write_text('{"schema": 1, "images": ')
    with pytest.raises(ProjectError, match="damaged"):
        pj.load_project(bad)
    bad.write_text("")
    with pytest.raises(ProjectError, match="empty"):
        pj.load_project(bad)
    bad.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(ProjectError, match="not a woolview project"):
        pj.load_project(bad)
    bad.write_text('{"hello": 1}')
    with pytest.raises(ProjectError, match="schema"):
        pj.load_project(bad)
    bad.write_text('{"schema": 99, "kind": "woolview-project"}')
    with pytest.raises(ProjectError, match="newer woolview"):
        pj.load_project(bad)
    bad.write_text('{"schema": 1, "kind": "woolview-project", "images": {}}')
    with pytest.raises(ProjectError, match="'images.before' is missing"):
        pj.load_project(bad)
    with pytest.raises(ProjectError, match="not found"):
        pj.load_project(tmp_path / "nope.woolview")


def test_invalid_config_is_a_project_error(tmp_path):
    before, after = _images(tmp_path)
    path = pj.save_project(tmp_path / "p.woolview", Project(before, after))
    doc = json.loads(path.read_text())
    doc["config"]["deform"]["mesh_spacing"] = 1
    path.write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match="configuration"):
        pj.load_project(path)


def test_missing_image_message(tmp_path):
    before, after = _images(tmp_path)
    path = pj.save_project(tmp_path / "p.woolview", Project(before, after))
    after.unlink()
    with pytest.raises(ImageLoadError, match="after image .* was not found"):
        pj.load_project(path)
    p = pj.load_project(path, check_images=False)
    assert p.missing_images() == [("after", after)]


def test_migration_hook(tmp_path, monkeypatch):
    before, after = _images(tmp_path)
    path = pj.save_project(tmp_path / "p.woolview", Project(before, after, name="x"))
    doc = json.loads(path.read_text())
    doc["schema"] = 0
    doc["title"] = doc.pop("name")
    path.write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match="no longer read"):
        pj.load_project(path)

    def from_0(d):
        d["name"] = d.pop("title")
        d["schema"] = 1
        return d

    monkeypatch.setitem(pj.MIGRATIONS, 0, from_0)
    assert pj.load_project(path).name == "x"


def test_autosave_and_recovery(tmp_path):
    before, after = _images(tmp_path)
    path = pj.save_project(tmp_path / "p.woolview", Project(before, after, matches=_table()))
    assert state.newer_autosave(path) is None
    edited = pj.load_project(path)
    edited.matches.remove(0)
    time.sleep(0.01)
    a = state.write_autosave(edited, path)
    assert a == tmp_path / "p.woolview.autosave"
    os.utime(a, (time.time() + 5, time.time() + 5))
    assert state.newer_autosave(path) == a
    rec = state.load_autosave(a)
    assert len(rec.matches) == 3 and rec.autosave_of == path.resolve()
    state.remove_autosave(a)
    assert state.newer_autosave(path) is None

    untitled = state.write_autosave(Project(before, after), None, name="my pair", session="abc")
    assert untitled.parent == state.recovery_dir()
    assert state.recovery_files() == [untitled]
    assert state.load_autosave(untitled).before == before


def test_recent_projects(tmp_path):
    before, after = _images(tmp_path)
    a = pj.save_project(tmp_path / "a.woolview", Project(before, after))
    b = pj.save_project(tmp_path / "b.woolview", Project(before, after))
    state.add_recent(a)
    state.add_recent(b)
    state.add_recent(a)
    assert state.recent_projects() == [a, b]
    b.unlink()
    assert state.recent_projects() == [a]


def test_dataset_pair_for_finds_marker_twins(tmp_path):
    before, after = _images(tmp_path)
    dp = dataset_pair_for(before, after)
    assert dp.before_markers is None and dp.after_markers is None
    (tmp_path / "before_markers.png").write_bytes(b"x")
    (tmp_path / "after_markers.png").write_bytes(b"x")
    dp = dataset_pair_for(before, after)
    assert dp.before_markers == tmp_path / "before_markers.png"
    assert dp.after_markers == tmp_path / "after_markers.png"


def test_dataset_pair_for_a_step_uses_the_dataset_names(tmp_path):
    """An after photo stood in for by the next step's before photo keeps the step's markers."""
    for stem in ("00_00", "00_00_markers", "00_02_markers", "01_00"):
        (tmp_path / f"{stem}.png").write_bytes(b"x")
    dp = dataset_pair_for(tmp_path / "00_00.png", tmp_path / "01_00.png")
    assert dp.name.endswith("/00") and dp.after_stand_in
    assert dp.after_markers == tmp_path / "00_02_markers.png"


def test_weights_round_trip_and_schema_1_migrates(tmp_path):
    before, after = _images(tmp_path)
    t = _table()
    t.weight[1] = 0.25
    path = pj.save_project(tmp_path / "p.woolview", Project(before, after, matches=t))
    assert list(pj.load_project(path).matches.weight) == [1.0, 0.25, 1.0, 1.0]
    doc = json.loads(path.read_text())
    doc["schema"] = 1
    doc["matches"]["columns"] = doc["matches"]["columns"][:-1]
    doc["matches"]["rows"] = [r[:-1] for r in doc["matches"]["rows"]]
    path.write_text(json.dumps(doc))
    back = pj.load_project(path)
    assert list(back.matches.weight) == [1.0] * 4
    assert list(back.matches.origin) == list(t.origin)


def _raster():
    d = np.full((9, 13), np.nan, np.float32)
    d[2:7, 3:11] = np.random.default_rng(0).gamma(0.5, 1.0, (5, 8)).astype(np.float32)
    d[4, 5] = 0.0
    return d


def test_flow_disagreement_round_trips_exactly(tmp_path):
    before, after = _images(tmp_path)
    d = _raster()
    path = pj.save_project(tmp_path / "p", Project(before, after, flow_disagreement=d))
    doc = json.loads(path.read_text())
    assert doc["flow_disagreement"]["shape"] == [9, 13]
    back = pj.load_project(path).flow_disagreement
    assert back.dtype == np.float32 and back.shape == d.shape
    assert np.array_equal(back, d, equal_nan=True)
    # none saved, or a file from before the field existed: None
    pj.save_project(path, Project(before, after))
    assert json.loads(path.read_text())["flow_disagreement"] is None
    doc.pop("flow_disagreement")
    path.write_text(json.dumps(doc))
    assert pj.load_project(path).flow_disagreement is None


@pytest.mark.parametrize("change, message", [
    (lambda r: {**r, "data": "not base64!"}, "not base64 of zlib"),
    (lambda r: {**r, "data": "aGVsbG8="}, "not base64 of zlib"),  # base64, not zlib
    (lambda r: {**r, "shape": [9, 12]}, "does not hold 9 x 12 float32 values"),
    (lambda r: {**r, "shape": [9, 14]}, "does not hold 9 x 14 float32 values"),
    (lambda r: {**r, "shape": [117]}, "shape must be \\[rows, columns\\]"),
    (lambda r: {**r, "shape": [0, 13]}, "shape must be"),
    (lambda r: {**r, "shape": [1 << 14, 1 << 14]}, "shape must be"),
    (lambda r: {**r, "dtype": "float64"}, "flow_disagreement.dtype"),
    (lambda r: {k: v for k, v in r.items() if k != "data"}, "'flow_disagreement.data' is missing"),
    (lambda r: [1, 2], "flow_disagreement: must be an object"),
    (lambda r: pj.RasterDoc.encode(np.array([[1.0, -0.5]])), "non-negative or NaN"),
    (lambda r: pj.RasterDoc.encode(np.array([[1.0, np.inf]])), "non-negative or NaN"),
])
def test_damaged_flow_disagreement_is_a_project_error(tmp_path, change, message):
    before, after = _images(tmp_path)
    path = pj.save_project(tmp_path / "p", Project(before, after, flow_disagreement=_raster()))
    doc = json.loads(path.read_text())
    doc["flow_disagreement"] = change(doc["flow_disagreement"])
    path.write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match=message) as err:
        pj.load_project(path)
    assert "flow_disagreement" in str(err.value)


def test_flow_disagreement_that_inflates_past_its_shape_is_refused_early():
    import base64
    import zlib

    bomb = base64.b64encode(zlib.compress(bytes(64 << 20), 9)).decode()  # 64 MB of zeros
    with pytest.raises(ProjectError, match="does not hold 2 x 2 float32 values"):
        pj.validate_document({"schema": pj.SCHEMA, "images": {"before": "b.png", "after": "a.png"},
                              "flow_disagreement": {"shape": [2, 2], "data": bomb}})
