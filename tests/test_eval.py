import csv
import json

import numpy as np
import pytest
from helpers import write_synthetic_dataset

from woolview.core.errors import Cancelled, ConfigError
from woolview.core.progress import CancelToken
from woolview.eval.markers_error import marker_errors, precision_recall, summarise
from woolview.eval.methods import parse_spec, validate_spec
from woolview.eval.runner import evaluate, results_csv, summary_markdown
from woolview.io import discover_dataset


class _GT:
    def __init__(self, before_xy, after_xy, removed):
        self.before_xy, self.after_xy, self.removed = before_xy, after_xy, removed


def test_marker_errors_against_a_known_map():
    h, w = 100, 200
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    map_x, map_y = xx + 5.0, yy - 2.0
    removed = np.zeros((h, w), bool)
    removed[:, 150:] = True
    b = np.array([[10.0, 10.0], [50.0, 50.0], [160.0, 40.0], [170.0, 60.0]])
    a = np.array([[15.0, 8.0], [80.0, 48.0], [np.nan, np.nan], [175.0, 58.0]])
    gt = _GT(b, a, np.array([False, False, True, False]))
    me = marker_errors(map_x, map_y, removed, gt)
    np.testing.assert_allclose(me.error, [0.0, 25.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(me.displacement, [np.hypot(5, 2), np.hypot(30, 2), np.hypot(5, 2)])
    assert me.moved.tolist() == [False, True, False]
    p, r = me.removed_precision_recall()
    assert r == 1.0 and p == 0.5  # marker 3 lies in the removed mask but was kept
    s = summarise([me])
    assert s["moved_n"] == 1 and s["moved_median_px"] == pytest.approx(25.0, abs=1e-3)
    assert s["median_mm"] == pytest.approx(0.54 * s["median_px"])


def test_markers_at_the_fleece_border_are_scored_and_outside_counted():
    """A marker whose bilinear neighbourhood crosses the map's NaN border is scored from
    its finite neighbours; one outside the map is unscored and counted, not dropped."""
    h, w = 60, 80
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    inside = xx < 40
    map_x = np.where(inside, xx + 3.0, np.nan).astype(np.float32)
    map_y = np.where(inside, yy, np.nan).astype(np.float32)
    b = np.array([[10.0, 10.0], [39.4, 20.0], [39.6, 30.0], [60.0, 30.0]])
    a = b + [3.0, 0.0]
    me = marker_errors(map_x, map_y, np.zeros((h, w), bool), _GT(b, a, np.zeros(4, bool)))
    # 39.4 is scored (60 % of its weight on the fleece); 39.6 and 60 lie outside
    np.testing.assert_allclose(me.error[:2], [0.0, 0.4], atol=1e-4)  # the edge pixel's value
    assert np.isnan(me.error[2:]).all()
    s = summarise([me])
    assert s["n"] == 2 and s["undefined"] == 2


def test_precision_recall_undefined_cases():
    p, r = precision_recall(np.zeros(3, bool), np.zeros(3, bool))
    assert np.isnan(p) and np.isnan(r)


def test_specs():
    assert parse_spec("sparse:deform.method=ed,filter.tau=0.3") == (
        "sparse", {"deform.method": "ed", "filter.tau": 0.3})
    validate_spec("sparse:deform.method=tps")
    with pytest.raises(ConfigError, match="unknown method"):
        validate_spec("magic")
    with pytest.raises(ConfigError):
        validate_spec("sparse:deform.method=wobble")
    with pytest.raises(ConfigError, match="key=value"):
        validate_spec("sparse:oops")


@pytest.fixture(scope="module")
def synthetic_dataset(tmp_path_factory):
    """Two synthetic pairs in the dataset layout (fleeceNN/SS_00[_markers].png ...)."""
    return write_synthetic_dataset(tmp_path_factory.mktemp("dataset"))


def test_evaluation_end_to_end(synthetic_dataset, monkeypatch):
    pairs = discover_dataset(synthetic_dataset)
    import woolview.eval.runner as runner

    real = runner.run_method

    def flaky(spec, pair, masks=None, cancel=None, **kw):
        if spec == "sparse:deform.method=tps" and pair.name == "fleece01/00":
            raise RuntimeError("boom")
        return real(spec, pair, masks, cancel, **kw)

    monkeypatch.setattr(runner, "run_method", flaky)
    seen = []
    ev = evaluate(pairs, ["identity", "rigid", "sparse", "sparse:deform.method=tps"],
                  progress=lambda t, f: seen.append(f))
    assert len(ev.runs) == 8 and seen[-1] == 1.0
    failed = [r for r in ev.runs if not r.ok]
    assert len(failed) == 1 and "boom" in failed[0].error
    for name in ev.ground_truth:
        gt = ev.ground_truth[name]
        assert gt.n_matched >= 20
    ident, sparse = ev.pooled("identity"), ev.pooled("sparse")
    assert sparse["n"] >= 40
    assert sparse["median_px"] < 0.3 * ident["median_px"]
    assert sparse["median_px"] < 2.0
    assert ev.pooled("sparse:deform.method=tps")["failed"] == 1
    rows = list(csv.DictReader(results_csv(ev).splitlines()))
    assert len(rows) == 8 and {r["method"] for r in rows} >= {"identity", "sparse"}
    md = summary_markdown(ev)
    assert "| sparse |" in md and "Failures" in md and "boom" in md
    # the generated marker photos are their unmarked photos with pins painted on: moving
    # the markers onto the unmarked photos keeps nearly all of them where they were
    assert ev.has_unmarked and set(ev.unmarked_shifts) == set(ev.ground_truth)
    for s in ev.unmarked_shifts.values():
        assert s["kept"] >= 0.9 * s["of"] and s["before_median_px"] < 0.5
    # these pairs' markers move less than MOVED_PX: no floor is claimed for them
    changes = np.concatenate([s["moved_truth_change_px"] for s in ev.unmarked_shifts.values()])
    assert ("A map exact on the unmarked photos would miss" in md) == (len(changes) > 0)
    on = ev.on_unmarked_photos()
    assert on.methods == ev.methods and not on.has_unmarked
    assert abs(on.pooled("sparse")["median_px"] - sparse["median_px"]) < 0.5


def test_cancel_stops_the_whole_evaluation(synthetic_dataset, monkeypatch):
    """A cancel is no failing pair: the run stops instead of recording it and going on."""
    import woolview.eval.runner as runner

    real = runner.run_method
    token = CancelToken()
    calls = []

    def cancel_during_first(spec, pair, masks=None, cancel=None, **kw):
        calls.append(pair.name)
        token.cancel()
        return real(spec, pair, masks, cancel, **kw)

    monkeypatch.setattr(runner, "run_method", cancel_during_first)
    with pytest.raises(Cancelled):
        evaluate(discover_dataset(synthetic_dataset), ["sparse", "rigid"], cancel=token)
    assert calls == ["fleece00/00"]


def test_held_out_models_score_each_fleece_with_its_own(synthetic_dataset, tmp_path,
                                                        monkeypatch):
    import woolview.eval.runner as runner
    from woolview.core.errors import WoolviewError
    from woolview.dense import held_out_model_path

    pairs = discover_dataset(synthetic_dataset)
    base = tmp_path / "dense_mlp.npz"
    with pytest.raises(WoolviewError, match="held-out dense model"):
        evaluate(pairs, ["dense"], held_out_models=base)
    for dp in pairs:
        held_out_model_path(base, dp.fleece).write_bytes(b"x")
    used = {}

    def record(spec, pair, masks=None, cancel=None, dense_model=None):
        used[pair.name] = dense_model
        raise RuntimeError("not run")

    monkeypatch.setattr(runner, "run_method", record)
    ev = evaluate(pairs, ["dense"], held_out_models=base)
    assert used == {dp.name: tmp_path / f"dense_mlp_without_{dp.fleece}.npz" for dp in pairs}
    # the unreadable models are named in the report; their runs fail, the evaluation does not
    cards = ev.classifiers["dense"]
    assert set(cards) == {dp.fleece for dp in pairs}
    assert all("cannot read dense model" in c["error"] for c in cards.values())
    assert "unreadable" in runner.classifiers_markdown(ev)


def test_report_names_the_classifiers_and_the_fleeces_they_saw(synthetic_dataset, tmp_path,
                                                             monkeypatch):
    import woolview.eval.runner as runner
    from woolview.dense import MLPEnsemble, held_out_model_path, load_weights, save_weights

    pairs = discover_dataset(synthetic_dataset)
    fleeces = sorted({dp.fleece for dp in pairs})
    assert fleeces == ["fleece00", "fleece01"]

    def fail(spec, pair, masks=None, cancel=None, dense_model=None):
        raise RuntimeError("not run")

    monkeypatch.setattr(runner, "run_method", fail)
    # the shipped classifier was trained on fleeces of these names: not held out
    ev = evaluate(pairs, ["sparse", "dense", "dense:dense.k=5"])
    assert set(ev.classifiers) == {"dense", "dense:dense.k=5"}
    shipped = load_weights()
    for fleece, c in ev.classifiers["dense"].items():
        assert c["model"] == "shipped" and c["saw_fleece"] is True
        assert c["members"] == (len(shipped.members) if isinstance(shipped, MLPEnsemble) else 1)
    md = runner.classifiers_markdown(ev)
    assert "Not held out: dense on fleece00; dense on fleece01;" in md
    # held-out models, each trained without its fleece
    base = tmp_path / "m.npz"
    for f in fleeces:
        other = [g for g in fleeces if g != f]
        ens = MLPEnsemble(list(shipped.members) if isinstance(shipped, MLPEnsemble)
                          else [shipped, shipped],
                          {**shipped.meta, "trained_on": other, "heldout_auc": 0.99})
        save_weights(held_out_model_path(base, f), ens)
    ev = evaluate(pairs, ["dense"], held_out_models=base)
    cards = ev.classifiers["dense"]
    assert {f: (c["model"], c["saw_fleece"], c["trained_on"]) for f, c in cards.items()} == {
        "fleece00": ("m_without_fleece00.npz", False, ["fleece01"]),
        "fleece01": ("m_without_fleece01.npz", False, ["fleece00"])}
    md = runner.classifiers_markdown(ev)
    assert "Not held out" not in md and "| dense | fleece00 | m_without_fleece00.npz |" in md
    assert runner.classifiers_markdown(evaluate(pairs, ["sparse"])) == ""


def test_eval_command_says_when_dense_was_not_held_out(synthetic_dataset, tmp_path,
                                                      monkeypatch):
    import json

    from typer.testing import CliRunner

    import woolview.eval.runner as runner
    from woolview.cli import app

    real = runner.run_method

    def dense_as_sparse(spec, pair, masks=None, cancel=None, dense_model=None):
        return real("sparse", pair, masks, cancel)

    monkeypatch.setattr(runner, "run_method", dense_as_sparse)
    out = tmp_path / "report"
    res = CliRunner().invoke(app, ["eval", str(synthetic_dataset), "-o", str(out), "-q",
                                   "--methods", "dense", "--workers", "0", "--no-overlays"])
    assert res.exit_code == 0, res.output
    assert "not held out: the dense classifier was trained on fleece00, fleece01" in res.output
    summary = (out / "summary.md").read_text()
    assert "### Dense classifiers" in summary and "Not held out" in summary
    pooled = json.loads((out / "pooled.json").read_text())
    assert pooled["dense_classifiers"]["dense"]["fleece00"]["saw_fleece"] is True


def test_report_and_cli(synthetic_dataset, tmp_path):
    from typer.testing import CliRunner

    from woolview.cli import app

    out = tmp_path / "report"
    res = CliRunner().invoke(app, ["eval", str(synthetic_dataset), "-o", str(out), "-q",
                                   "--methods", "identity,sparse",
                                   "--ablation", "detectors", "--pairs", "fleece00",
                                   "--synthetic", "1"])
    assert res.exit_code == 0, res.output
    for f in ["results.csv", "summary.md", "violin_moved.png", "violin_all.png", "pooled.json",
              "overlays/fleece00_00.png", "ablation_detectors/correspondences.png",
              "ablation_detectors/detectors.md"]:
        assert (out / f).is_file(), f
    pooled = json.loads((out / "pooled.json").read_text())
    assert set(pooled) == {"methods", "methods_unmarked_photos", "detectors", "synthetic"}
    assert (out / "unmarked" / "results.csv").is_file()
    assert "against the truth on the unmarked photos" in (out / "summary.md").read_text()
    assert "Synthetic pairs with exact truth" in (out / "summary.md").read_text()
    assert "Detectors" in (out / "summary.md").read_text()
    bad = CliRunner().invoke(app, ["eval", str(synthetic_dataset), "-o", str(out), "--methods",
                                   "identity,nosuch"])
    assert bad.exit_code == 2 and "unknown method" in bad.output


def test_method_list_splitting():
    from woolview.cli import _split_specs

    assert _split_specs("identity, sparse:deform.method=ed,deform.mesh_spacing=8,dis") == [
        "identity", "sparse:deform.method=ed,deform.mesh_spacing=8", "dis"]


def test_markers_command_exports_every_format(synthetic_dataset, tmp_path):
    from typer.testing import CliRunner

    from woolview.cli import app
    from woolview.markers.export import read_cvat, read_markers_csv

    out = tmp_path / "markers"
    res = CliRunner().invoke(app, ["markers", str(synthetic_dataset), "-o", str(out), "-q",
                                   "--pairs", "fleece01", "--no-overlays"])
    assert res.exit_code == 0, res.output
    rows = read_markers_csv(out / "markers.csv")
    assert len(rows) >= 30 and {r["pair"] for r in rows} == {"fleece01/00"}
    assert len(read_cvat(out / "cvat_annotations.xml")["images"]) == 2
    assert len(list((out / "labelme").glob("*.json"))) == 2
    bad = CliRunner().invoke(app, ["markers", str(synthetic_dataset), "-o", str(out),
                                   "--formats", "csv,pdf"])
    assert bad.exit_code == 2 and "unknown export format" in bad.output


def test_synthetic_evaluation_scores_the_skirting_line():
    from woolview.eval.synthetic import evaluate_synthetic, synthetic_markdown

    rows = evaluate_synthetic(["identity", "sparse"], [5], size=(924, 386))
    by = {r["method"]: r for r in rows}
    assert by["sparse"]["ok"] and by["identity"]["ok"]
    assert by["sparse"]["map_mean_px"] < 0.3 * by["identity"]["map_mean_px"]
    assert by["sparse"]["line_median_px"] < by["identity"]["line_median_px"]
    assert by["sparse"]["removed_iou"] > by["identity"]["removed_iou"]
    assert "| sparse | 1 (0) |" in synthetic_markdown(rows)


def _fake_run(pair, method, errors, moved, origin=None, edge=None):
    from woolview.eval.markers_error import MarkerErrors

    n = len(errors)
    xy = np.column_stack([np.arange(n, dtype=float) * 10 + 5, np.full(n, 20.0)])
    me = MarkerErrors(before_xy=xy, after_xy=xy, predicted=xy, error=np.asarray(errors, float),
                      displacement=np.where(moved, 40.0, 2.0), removed_truth=np.zeros(0, bool),
                      removed_predicted=np.zeros(0, bool))
    from woolview.eval.runner import PairRun

    return PairRun(pair, method, True, 1.0, n_matches=None if origin is None else len(origin),
                   n_edge_matches=None if edge is None else int(np.sum(edge)), markers=me,
                   matches_before_xy=None if origin is None else xy[: len(origin)],
                   matches_after_xy=None if origin is None else xy[: len(origin)] + 1,
                   matches_origin=None if origin is None else np.asarray(origin),
                   matches_near_edge=None if edge is None else np.asarray(edge, bool))


def test_per_fleece_table_and_origin_counts():
    from woolview.eval.runner import Evaluation, origin_counts, per_fleece_markdown

    runs = [
        _fake_run("fleece00/00", "sparse", [1, 30, 50], [False, True, True]),
        _fake_run("fleece00/01", "sparse", [2, 10], [False, True]),
        _fake_run("fleece01/00", "sparse", [4, 4], [False, False],
                  origin=["sparse", "dense", "dense"], edge=[False, True, False]),
    ]
    ev = Evaluation(["sparse"], runs, {}, {})
    md = per_fleece_markdown(ev)
    rows = [ln for ln in md.splitlines() if ln.startswith("| fleece0")]
    assert len(rows) == 2
    f0 = [c.strip() for c in rows[0].split("|")[1:-1]]
    # fleece00 pools its two pairs: moved errors 30, 50, 10
    assert f0[:4] == ["fleece00", "sparse", "2", "3"] and f0[4] == "30.0" and f0[5] == "30.0"
    f1 = [c.strip() for c in rows[1].split("|")[1:-1]]
    assert f1[3] == "0" and f1[8] == "3" and f1[9] == "1"
    assert origin_counts(runs[2]) == {"sparse": (1, 0), "dense": (2, 1)}
    assert origin_counts(runs[0]) == {}


def test_added_matches_figure(tmp_path):
    from woolview.eval.plots import added_matches_figure

    run = _fake_run("fleece01/00", "dense", [4, 4, 4], [False] * 3,
                    origin=["sparse", "dense", "dense"], edge=[False, True, False])
    img = np.full((60, 120, 3), 128, np.uint8)
    mask = np.zeros((60, 120), bool)
    mask[5:55, 5:115] = True
    p = added_matches_figure(img, img, run, tmp_path / "f.png", after_mask=mask)
    from woolview.eval.plots import ORIGIN_COLOURS
    from woolview.io import load_image

    out = load_image(p).astype(int)

    def near(colour: str) -> int:
        rgb = np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])
        return int((np.abs(out - rgb).max(axis=2) < 40).sum())

    # the dots are drawn in their origin's colour (the grey photo has neither), and the
    # legend swatches too: green for sparse, blue for dense, nothing for unused origins
    assert near(ORIGIN_COLOURS["sparse"]) > 0 and near(ORIGIN_COLOURS["dense"]) > 0
    assert near(ORIGIN_COLOURS["manual"]) == 0
    with pytest.raises(ValueError, match="no correspondences"):
        added_matches_figure(img, img, _fake_run("a/00", "rigid", [1], [False]), tmp_path / "g.png")


def test_write_evaluation_draws_added_matches_per_pair(synthetic_dataset, tmp_path):
    from woolview.eval.report import write_evaluation
    from woolview.eval.runner import Evaluation

    dp = discover_dataset(synthetic_dataset)[0]
    runs = [_fake_run(dp.name, "dense", [3, 40], [False, True], origin=["sparse", "dense"],
                      edge=[False, True]),
            _fake_run(dp.name, "sparse", [3, 40], [False, True], origin=["sparse", "sparse"],
                      edge=[False, False])]
    res = write_evaluation(Evaluation(["dense", "sparse"], runs, {}, {dp.name: dp}), tmp_path,
                           title="t")
    made = sorted(p.name for p in (tmp_path / "correspondences").iterdir())
    assert made == [f"{dp.name.replace('/', '_')}_dense.png"]  # all-sparse runs get none
    assert "| dense |" in res["summary"]


def test_unmarked_table_gives_the_floor_of_the_as_found_figures():
    """The moved markers' change of true displacement, pooled over the pairs, is what a
    map exact on the unmarked photos scores against the markers as found."""
    from woolview.eval.runner import Evaluation, unmarked_markdown

    shift = {"of": 10, "kept": 9, "before_median_px": 1.0, "after_median_px": 2.0,
             "truth_change_median_px": 3.0}
    ev = Evaluation(["sparse"], [], {}, {}, unmarked_shifts={
        "fleece00/00": {**shift, "moved_truth_change_px": np.arange(1.0, 11.0)},
        "fleece00/01": {**shift, "moved_truth_change_px": np.array([20.0])},
        "fleece00/02": {**shift, "moved_truth_change_px": np.empty(0)},
    })
    text = "\n".join(unmarked_markdown(ev))
    assert "| fleece00/01 | 9 / 10 | 1.0 | 2.0 | 3.0 |" in text
    moved = np.r_[np.arange(1.0, 11.0), 20.0]
    assert (f"over the 11 kept markers that moved more than 20 px as found, a median of "
            f"{np.median(moved):.1f} px and a p90 of {np.percentile(moved, 90):.1f} px") in text
    ev.unmarked_shifts = {"fleece00/00": {**shift, "moved_truth_change_px": np.empty(0)}}
    assert "A map exact" not in "\n".join(unmarked_markdown(ev))
