"""The material fit (thesis 5.3-5.6) on a tiny synthetic pull: the loss of a simulation
scored against its own output is zero, CMA-ES recovers a known stiffness, a stopped and
resumed fit ends where an uninterrupted one ends, and the fit writes nothing unasked."""

import json
import math

import numpy as np
import pytest

pytest.importorskip("warp")
pytest.importorskip("cma")

from test_physics_simulate import PULL, synthetic_pair  # noqa: E402
from woolview.core.errors import Cancelled, ConfigError  # noqa: E402
from woolview.core.progress import CancelToken  # noqa: E402
from woolview.executor import SerialExecutor  # noqa: E402
from woolview.physics import build_body, parse_pull, simulate  # noqa: E402
from woolview.physics.fit import (  # noqa: E402
    PENALTY,
    FitCase,
    FitError,
    FitSettings,
    ParamRange,
    fit_material,
    load_case,
    material_from_unit,
    prepare_case,
    save_case,
    score_simulation,
    silhouette,
    unit_from_material,
)
from woolview.physics.material import MaterialParams, SolverSettings  # noqa: E402

MM_PER_PX = 2.0
PARTICLES = 1000
CLUSTERS = 30
TRUE_E = 2000.0
SOLVER = SolverSettings(hold_time=0.05)
ELASTIC = {"sigma_crit": 1.0e6}  # no damage: the loss is a smooth function of the stiffness


def _settings(**kw):
    base = dict(space=[ParamRange(name="youngs_modulus", low=500.0, high=20000.0)], popsize=6,
                generations=6, sigma0=0.2, seed=0,
                start=MaterialParams(youngs_modulus=6000.0, **ELASTIC), solver=SOLVER,
                particles=PARTICLES, clusters=CLUSTERS, mm_per_px=MM_PER_PX)
    base.update(kw)
    return FitSettings(**base)


def _case_from(result, before, mask, cut, spacing_px):
    """A case whose 'after photo' is the simulation's own end state: the silhouette of
    the kept wool's particles, and correspondences from particles near the cut."""
    from scipy import ndimage

    rest, final = result.rest_px, result.positions_px(-1)
    h, w = cut.shape
    rx, ry = rest[:, 0].astype(int), rest[:, 1].astype(int)
    kept = ~cut[ry, rx]
    dist = ndimage.distance_transform_edt(~cut)
    near = np.nonzero(kept & (dist[ry, rx] <= 60))[0]
    return FitCase(name="synthetic", before=before, before_mask=mask,
                   after_mask=silhouette(final[kept], (h, w), radius_px=spacing_px), removed=cut,
                   before_xy=rest[near], after_xy=final[near], band=dist <= 40,
                   pull=parse_pull(PULL))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    before, _, inside, cut = synthetic_pair()
    body = build_body(before, inside, particles=PARTICLES, mm_per_px=MM_PER_PX, n_clusters=CLUSTERS)
    truth = simulate(body, parse_pull(PULL), material=MaterialParams(youngs_modulus=TRUE_E, **ELASTIC),
                     solver=SOLVER, frames=1)
    spacing_px = body.spacing / body.m_per_px
    case = _case_from(truth, before, inside, cut, spacing_px)
    path = save_case(case, tmp_path_factory.mktemp("cases") / "synthetic.npz")
    return {"body": body, "truth": truth, "case": case, "path": path, "spacing_px": spacing_px}


@pytest.fixture(scope="module")
def uninterrupted(scene, tmp_path_factory):
    """The reference fit, run in an empty working folder with its state file there."""
    work = tmp_path_factory.mktemp("fit")
    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    seen = []
    try:
        result = fit_material([scene["path"]], _settings(), state_path=work / "state.json",
                              progress=lambda s, f: seen.append((s, f)))
    finally:
        mp.undo()
    return {"result": result, "work": work, "progress": seen}


def test_loss_is_zero_against_its_own_output_and_one_per_term_at_rest(scene):
    case, truth, sp = scene["case"], scene["truth"], scene["spacing_px"]
    own = score_simulation(truth, case, spacing_px=sp)
    assert own["loss"] == 0.0 and own["corr_mse_px2"] == 0.0 and own["pixel_error"] == 0.0
    assert own["matches"] == len(case.before_xy) > 50
    rest = score_simulation(truth, case, spacing_px=sp, frame=0)  # the unpulled fleece
    assert rest["corr"] == pytest.approx(1.0) and rest["pixel"] == pytest.approx(1.0)
    assert rest["loss"] == pytest.approx(2.0)
    stiffer = simulate(scene["body"], case.pull, material=MaterialParams(youngs_modulus=4 * TRUE_E,
                                                                         **ELASTIC),
                       solver=SOLVER, frames=1)
    other = score_simulation(stiffer, case, spacing_px=sp, corr_weight=1.0, pixel_weight=0.0)
    assert 0.05 < other["loss"] == other["corr"] and other["corr_rmse_px"] > 2.0


def test_case_round_trip(scene, tmp_path):
    case = load_case(scene["path"])
    np.testing.assert_array_equal(case.before_xy, scene["case"].before_xy)
    np.testing.assert_array_equal(case.band, scene["case"].band)
    assert case.pull == scene["case"].pull and case.name == "synthetic"
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="cannot read fit case"):
        load_case(tmp_path / "bad.npz")


def test_param_ranges_map_both_ways():
    r = ParamRange(name="youngs_modulus", low=1e3, high=1e5)
    assert r.from_unit(0.5) == pytest.approx(1e4) and r.to_unit(1e4) == pytest.approx(0.5)
    z = ParamRange(name="inextensibility", low=0.0, high=10.0, scale="log1p")
    assert z.from_unit(0.0) == 0.0 and z.from_unit(1.0) == pytest.approx(10.0)
    assert z.to_unit(z.from_unit(0.3)) == pytest.approx(0.3)
    m = material_from_unit([0.5], [r], MaterialParams(density=90.0))
    assert m.youngs_modulus == pytest.approx(1e4) and m.density == 90.0
    assert unit_from_material(m, [r])[0] == pytest.approx(0.5)
    for bad in ({"name": "stiffness", "low": 1, "high": 2},
                {"name": "youngs_modulus", "low": 0.0, "high": 2.0},
                {"name": "youngs_modulus", "low": 3.0, "high": 2.0}):
        with pytest.raises(ValueError):
            ParamRange(**bad)


def test_cma_es_recovers_a_known_stiffness(uninterrupted):
    res = uninterrupted["result"]
    e = res.material.youngs_modulus
    print(f"fitted E {e:.0f} Pa (truth {TRUE_E:.0f}); best per generation "
          f"{[round(g['best_loss'], 3) for g in res.generations]}")
    assert abs(math.log(e / TRUE_E)) < math.log(1.15)
    assert res.loss < 0.2 * res.start["loss"]
    assert len(res.generations) == 6 and all(len(g["candidates"]) == 6 for g in res.generations)
    assert res.material.sigma_crit == ELASTIC["sigma_crit"]  # not fitted: kept from the start
    fr = [f for s, f in uninterrupted["progress"] if s == "fit"]
    assert fr == sorted(fr) and fr[-1] == 1.0


def test_the_fit_writes_only_its_state(uninterrupted):
    assert sorted(p.name for p in uninterrupted["work"].iterdir()) == ["state.json"]
    state = json.loads((uninterrupted["work"] / "state.json").read_text())
    assert state["format"] == "woolview-material-fit/1" and state["best"]["loss"] == (
        uninterrupted["result"].loss)


def test_resume_gives_the_same_result_as_an_uninterrupted_run(scene, uninterrupted, tmp_path):
    state = tmp_path / "state.json"
    token = CancelToken()
    seen = []

    def stop_after_ten(rec):
        seen.append(rec)
        if len(seen) == 10:  # the start material and 9 of generation 1 and 2
            token.cancel()

    with pytest.raises(Cancelled):
        fit_material([scene["path"]], _settings(), state_path=state, on_candidate=stop_after_ten,
                     cancel=token)
    stopped = json.loads(state.read_text())
    assert sum(c["loss"] is not None for g in stopped["generations"] for c in g["candidates"]) == 9
    again = []
    resumed = fit_material([scene["path"]], _settings(), state_path=state,
                           on_candidate=again.append)
    ref = uninterrupted["result"]
    assert resumed.material == ref.material and resumed.loss == ref.loss
    assert resumed.best["x"] == ref.best["x"]
    for g_res, g_ref in zip(resumed.generations, ref.generations, strict=True):
        assert [c["x"] for c in g_res["candidates"]] == [c["x"] for c in g_ref["candidates"]]
        assert [c["loss"] for c in g_res["candidates"]] == [c["loss"] for c in g_ref["candidates"]]
        assert g_res["mean"] == g_ref["mean"] and g_res["sigma"] == g_ref["sigma"]
    assert len(again) == 37  # every candidate reported, from the state or evaluated


def test_a_state_of_other_settings_is_refused(scene, uninterrupted):
    with pytest.raises(FitError, match="other settings"):
        fit_material([scene["path"]], _settings(popsize=5),
                     state_path=uninterrupted["work"] / "state.json")
    with pytest.raises(FitError, match="other settings"):
        fit_material([scene["path"]], _settings(pull_order="in_turn"),
                     state_path=uninterrupted["work"] / "state.json")
    # a state written before the pull order existed holds no pull_order: it still resumes
    assert "pull_order" not in _settings().fingerprint()
    assert _settings(pull_order="in_turn").fingerprint()["pull_order"] == "in_turn"


class _Recording(SerialExecutor):
    """Runs the tasks here, last first, and says it is a cluster: records resources."""

    in_process = False

    def __init__(self):
        self.resources = []

    def map_unordered(self, fn, items, *, resources=None, cancel=None, label=None):
        self.resources.append(resources)
        yield from super().map_unordered(fn, list(items)[::-1], cancel=cancel)


def test_tasks_in_any_order_give_the_same_generation(scene, uninterrupted):
    ex = _Recording()
    res = fit_material([scene["path"]], _settings(generations=1), executor=ex)
    ref = uninterrupted["result"].generations[0]
    assert [c["loss"] for c in res.generations[0]["candidates"]] == [
        c["loss"] for c in ref["candidates"]]
    assert ex.resources == [None, None]  # cpu: no GPU asked for


def test_cuda_candidates_ask_for_one_gpu_each_and_failures_are_reported(scene):
    ex = _Recording()
    with pytest.raises(FitError, match="no candidate could be simulated"):
        # a substep budget nothing fits in: every candidate fails before it runs
        fit_material([scene["path"]], _settings(generations=1, max_substeps=100), executor=ex,
                     device="cuda")
    assert ex.resources == [{"GPU": 1}]


def test_failed_candidates_score_the_penalty(scene):
    s = _settings(generations=1, popsize=4, space=[
        ParamRange(name="youngs_modulus", low=500.0, high=2.0e6)], sigma0=0.5,
        max_substeps=1500)
    res = fit_material([scene["path"]], s)
    losses = [c["loss"] for c in res.generations[0]["candidates"]]
    failed = [c for c in res.generations[0]["candidates"] if not c["ok"]]
    assert failed and all(c["loss"] == PENALTY for c in failed)
    assert all("substeps" in t["error"] for c in failed for t in c["cases"].values())
    assert res.loss < PENALTY and res.loss == min([res.start["loss"], *losses])


def test_a_user_pull_whose_grippers_meet_is_refused_before_any_candidate(scene):
    from woolview.physics import RegistrationArrays

    before, _, inside, cut = synthetic_pair()
    ys, xs = np.nonzero(inside & ~cut)
    b = np.column_stack([xs, ys])[::97].astype(float)
    reg = RegistrationArrays(cut, inside, inside & ~cut, b, b + 1.0)
    one = {"radius": 10, "speed": 0.3, "duration": 0.3}
    head_on = parse_pull([{**one, "position": [300, 120], "direction": [1, 0]},
                          {**one, "position": [340, 120], "direction": [-1, 0]}])
    with pytest.raises(ConfigError, match="grippers 1 and 2 of the pull come within one simulation cell"):
        prepare_case("meeting", before, reg, _settings(), pull=head_on)
    apart = parse_pull([{**one, "position": [300, 60], "direction": [1, 0]},
                        {**one, "position": [300, 180], "direction": [1, 0]}])
    assert prepare_case("apart", before, reg, _settings(), pull=apart).pull == apart
