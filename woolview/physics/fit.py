"""Material fit by CMA-ES: the simulated pull made to look like the real one (thesis 5.3-5.6).

A *case* is one training pair prepared for the fit (:func:`prepare_case`): the before
photo, both fleece masks, the removed wool and the correspondences of a ``dense``
registration near the tear, and the pull inferred from that registration.  A
candidate material is scored on every case by simulating the pull
(:func:`~woolview.physics.driver.simulate`) and comparing the end state with the
after photo (:func:`score_simulation`):

* ``E_corr`` (eq. 5.3): mean squared distance between the after positions of the
  correspondences near the tear and the simulated positions of the particles that
  started at their before positions (the matches far from the removed wool are
  dropped, as in 5.5.3.1);
* ``E_pixel`` (eq. 5.4): 1 - pixel agreement between the simulated silhouette of
  the kept wool and the after fleece mask in the band along the tear where the
  fibres stretch.

Both are divided by what the unpulled fleece (the simulation's rest state) scores,
so that neither dominates: 1 means "no better than not simulating", 0 a perfect
match, and the loss (eq. 5.2) is their weighted sum.

:func:`fit_material` runs CMA-ES (the ``cma`` package; its own files and printing
off) over chosen material parameters in normalised, log-scaled bounds.  The
candidates of a generation are evaluated through one
:class:`~woolview.executor.Executor` (one task per candidate and case; one per GPU
with ``resources={"GPU": 1}``).  A JSON state file written atomically after every
finished task makes the fit resumable: a resumed fit replays the same seeded
generations, takes the losses it already has from the file and evaluates only the
rest, so it ends where an uninterrupted fit ends.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..core.atomic import atomic_save_npz, atomic_write_json
from ..core.errors import ConfigError, WoolviewError
from ..core.progress import CancelArg, ProgressCallback, check_cancel, report
from ..executor import Executor, SerialExecutor, current_cancel, failure_message
from .body import DEFAULT_MM_PER_PX, build_body
from .material import MaterialParams, SimulationParams, SolverSettings
from .mpm import SimulationError
from .pull import PullPath, RegistrationArrays, first_meeting, parse_pull, two_cells_px

__all__ = [
    "DEFAULT_SPACE", "FitCase", "FitError", "FitResult", "FitSettings", "PENALTY", "ParamRange",
    "evaluate_candidate", "fit_material", "fit_settings", "load_case", "material_from_unit", "plot_history",
    "prepare_case", "save_case", "score_simulation", "silhouette", "unit_from_material",
]

STATE_FORMAT = "woolview-material-fit/1"
CASE_FORMAT = "woolview-fit-case/1"
PENALTY = 100.0
"""Loss of a candidate whose simulation failed (blew up, left its grid, or needed more
substeps than the budget): worse than any simulation that ran (CMA-ES uses ranks)."""


class FitError(WoolviewError):
    """The fit cannot go on: a state file of another fit, cases that cannot be
    simulated at all."""


# ---- the search space ---------------------------------------------------------

class ParamRange(BaseModel):
    """One fitted material parameter and its bounds.

    CMA-ES searches ``u`` in [0, 1]; ``scale`` maps it to the parameter:
    ``log``: ``low * (high/low)**u``; ``log1p``: the same on ``1 + value`` (for a
    parameter whose range starts at 0); ``linear``: ``low + u (high - low)``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    low: float
    high: float
    scale: Literal["log", "log1p", "linear"] = "log"

    @field_validator("name")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in MaterialParams.model_fields:
            raise ValueError(f"{v!r} is not a material parameter; choose from "
                             f"{', '.join(MaterialParams.model_fields)}")
        return v

    @model_validator(mode="after")
    def _ordered(self) -> "ParamRange":
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"{self.name}: bounds must be finite with low < high")
        if self.scale == "log" and self.low <= 0:
            raise ValueError(f"{self.name}: a log scale needs low > 0 (use log1p from 0)")
        if self.scale == "log1p" and self.low < 0:
            raise ValueError(f"{self.name}: a log1p scale needs low >= 0")
        return self

    def _t(self, v: float) -> float:
        if self.scale == "log":
            return math.log(v)
        if self.scale == "log1p":
            return math.log1p(v)
        return float(v)

    def from_unit(self, u: float) -> float:
        u = min(1.0, max(0.0, float(u)))
        a, b = self._t(self.low), self._t(self.high)
        t = a + u * (b - a)
        if self.scale == "log":
            return math.exp(t)
        if self.scale == "log1p":
            return math.expm1(t)
        return t

    def to_unit(self, value: float) -> float:
        """``value`` in [0, 1] coordinates (clipped to the bounds)."""
        v = min(self.high, max(self.low, float(value)))
        a, b = self._t(self.low), self._t(self.high)
        return (self._t(v) - a) / (b - a)


DEFAULT_SPACE: tuple[ParamRange, ...] = (
    ParamRange(name="youngs_modulus", low=1.0e3, high=3.0e4),
    ParamRange(name="fibre_scale", low=1.0, high=40.0),
    ParamRange(name="eta", low=0.01, high=1.0),
    ParamRange(name="inextensibility", low=0.0, high=10.0, scale="log1p"),
    ParamRange(name="sigma_crit", low=10.0, high=3000.0),
)
"""The thesis's parameters (5.4): Young's modulus E, fibre scale gamma, the damage
viscosity eta (its "viscosity"), inextensibility rho and the damage threshold
sigma_crit (its sigma_pos)."""


def material_from_unit(u: np.ndarray, space: tuple[ParamRange, ...] | list[ParamRange],
                       start: MaterialParams) -> MaterialParams:
    """The material of normalised coordinates ``u`` (the other parameters from ``start``)."""
    values = start.model_dump()
    for r, ui in zip(space, np.asarray(u, np.float64).ravel()):
        values[r.name] = r.from_unit(float(ui))
    try:
        return MaterialParams(**values)
    except ValidationError as exc:
        raise ConfigError(f"a candidate material is invalid: {exc.errors()[0]['msg']}") from None


def unit_from_material(material: MaterialParams,
                       space: tuple[ParamRange, ...] | list[ParamRange]) -> np.ndarray:
    """``(D,)`` normalised coordinates of ``material`` (clipped to the bounds)."""
    return np.array([r.to_unit(getattr(material, r.name)) for r in space])


class FitSettings(BaseModel):
    """Everything that decides a material fit's result (the state file records it).

    ``generations`` may grow between a stop and a resume (the fit goes on); every
    other field must be the same for a resume.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    space: list[ParamRange] = Field(default_factory=lambda: list(DEFAULT_SPACE), min_length=1)
    popsize: int = Field(9, ge=2, le=1000, description="candidates per generation (thesis: 9)")
    generations: int = Field(8, ge=1, le=1000, description="CMA-ES iterations (thesis: 8)")
    sigma0: float = Field(0.25, gt=0.0, le=1.0, description="initial step in [0, 1] units")
    seed: int = Field(0, ge=0, le=2**31 - 2, description="seeds CMA-ES and the particles")
    start: MaterialParams = Field(default_factory=MaterialParams,
                                  description="the first mean; parameters not fitted stay as here")
    evaluate_start: bool = Field(True, description="also score the start material (generation 0)")
    solver: SolverSettings = Field(default_factory=SolverSettings)
    max_substeps: int = Field(
        100_000, ge=100, le=10_000_000,
        description="a candidate needing more substeps is not run and scores PENALTY")
    particles: int = Field(50_000, ge=100, le=5_000_000, description="particles per fleece")
    clusters: int = Field(800, ge=1, le=100_000, description="SLIC fibre clusters")
    mm_per_px: float = Field(DEFAULT_MM_PER_PX, gt=0.0)
    pull_speed: float = Field(0.1, gt=0.0, le=10.0, description="gripper speed, m/s")
    pull_model: Literal["region", "point"] = Field(
        "region", description="inferred pull: hold the whole removed piece (region) or one "
        "disc per removed region (point, infer_pull)")
    pull_order: Literal["together", "in_turn"] = Field(
        "together", description="inferred pull: the removed pieces all at once or one after "
        "the other")
    corr_weight: float = Field(1.0, ge=0.0, le=1e3, description="weight of E_corr")
    pixel_weight: float = Field(1.0, ge=0.0, le=1e3, description="weight of E_pixel")
    corr_band_px: float = Field(
        150.0, gt=0.0, description="correspondences farther than this from the removed wool "
        "are dropped (5.5.3.1)")
    max_correspondences: int = Field(400, ge=1, le=1_000_000,
                                     description="correspondences kept per case (thinned evenly)")
    pixel_band_px: float = Field(
        100.0, gt=0.0, description="E_pixel compares the pixels within this of the removed wool")

    @model_validator(mode="after")
    def _distinct(self) -> "FitSettings":
        names = [r.name for r in self.space]
        if len(set(names)) != len(names):
            raise ValueError(f"a parameter is fitted twice: {names}")
        if self.corr_weight == 0 and self.pixel_weight == 0:
            raise ValueError("corr_weight and pixel_weight cannot both be 0")
        return self

    def fingerprint(self) -> dict:
        """What a resume must agree on (all but ``generations``; ``pull_order`` only when
        the pieces are taken in turn, so that a fit begun before it existed resumes)."""
        fp = self.model_dump(mode="json", exclude={"generations"})
        if fp.get("pull_order") == "together":
            del fp["pull_order"]
        return fp

    def fit_solver(self) -> SolverSettings:
        return self.solver.model_copy(update={"max_substeps": self.max_substeps})


def fit_settings(**values) -> FitSettings:
    """A validated :class:`FitSettings`; bad values raise :class:`ConfigError` (one line)."""
    try:
        return FitSettings(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"])
        msg = str(first["msg"]).removeprefix("Value error, ")
        raise ConfigError(f"invalid fit setting {where}: {msg}" if where
                          else f"invalid fit settings: {msg}") from None


# ---- cases ---------------------------------------------------------------------

@dataclass
class FitCase:
    """One training pair, ready to score simulations against.

    Attributes
    ----------
    name : str
    before : (H, W, 3) uint8
        The before photo (fibre clusters and directions come from it).
    before_mask, after_mask, removed : (H, W) bool
        The fleeces and the wool a registration found removed (before frame).
    before_xy, after_xy : (M, 2) float64
        The registration's correspondences near the tear (eq. 5.3's F^1, F^2).
    band : (H, W) bool
        Where E_pixel compares the silhouette with the after fleece.
    pull : PullPath
    info : dict
    """

    name: str
    before: np.ndarray
    before_mask: np.ndarray
    after_mask: np.ndarray
    removed: np.ndarray
    before_xy: np.ndarray
    after_xy: np.ndarray
    band: np.ndarray
    pull: PullPath
    info: dict = field(default_factory=dict)


def _thin(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of at most ``count`` of ``points`` spread evenly over the area they
    cover: one per cell of the finest square grid that leaves at most ``count`` cells."""
    n = len(points)
    if n <= count:
        return np.arange(n)
    lo = points.min(axis=0)

    def firsts(cell: float) -> np.ndarray:
        key = np.floor((points - lo) / cell).astype(np.int64)
        return np.unique(key[:, 0] * 1_000_003 + key[:, 1], return_index=True)[1]

    small, large = 1e-6, float(np.ptp(points, axis=0).max()) + 1.0
    for _ in range(40):  # bisect the cell size on the number of occupied cells
        mid = math.sqrt(small * large)
        if len(firsts(mid)) > count:
            small = mid
        else:
            large = mid
    return np.sort(firsts(large))


def prepare_case(
    name: str,
    before: np.ndarray,
    registration: RegistrationArrays,
    settings: FitSettings | None = None,
    *,
    pull: PullPath | None = None,
) -> FitCase:
    """A training case from a registration (the ``dense`` preset's, thesis 5.5.3.1).

    Parameters
    ----------
    name : str
    before : (H, W, 3) uint8
    registration : RegistrationArrays
        Removed wool, both fleece masks and the correspondences.
    settings : FitSettings, optional
        ``corr_band_px``, ``max_correspondences``, ``pixel_band_px``, ``pull_speed``,
        ``pull_model``.
    pull : PullPath, optional
        Default: inferred from ``registration`` (thesis 6.2) by ``pull_model``.

    Raises
    ------
    EmptyMaskError
        Nothing was removed (no pull to infer, no tear to fit).
    FitError
        No correspondence lies near the tear.
    """
    from scipy import ndimage

    s = settings or FitSettings()
    reg = registration
    before = np.ascontiguousarray(np.asarray(before)[..., :3])
    if before.shape[:2] != reg.removed.shape:
        raise ConfigError(f"{name}: the photo is {before.shape[1]}x{before.shape[0]} px but the "
                          f"registration {reg.removed.shape[1]}x{reg.removed.shape[0]} px")
    removed = reg.removed & reg.before_mask
    from .correspond import infer_pull_as

    the_pull = pull or infer_pull_as(reg, s.pull_model, speed=s.pull_speed,
                                     m_per_px=s.mm_per_px / 1000.0, particles=s.particles,
                                     order=s.pull_order)
    if pull is not None:  # an inferred pull is stopped before its grippers meet
        cell_px = 0.5 * two_cells_px(reg.before_mask.sum(), s.particles)
        meeting = first_meeting(pull, m_per_px=s.mm_per_px / 1000.0, gap_px=cell_px)
        if meeting is not None:
            t_meet, i, j = meeting
            raise ConfigError(
                f"{name}: grippers {i + 1} and {j + 1} of the pull come within one simulation "
                f"cell ({cell_px:.0f} px at {s.particles} particles) of each other at t = "
                f"{t_meet:.2f} s; every candidate would fail: stop them earlier or move them apart")
    dist = ndimage.distance_transform_edt(~removed) if removed.any() else np.full(removed.shape, np.inf)
    h, w = removed.shape
    bx = np.clip(np.round(reg.before_xy[:, 0]).astype(int), 0, w - 1)
    by = np.clip(np.round(reg.before_xy[:, 1]).astype(int), 0, h - 1)
    near = (dist[by, bx] <= s.corr_band_px) & reg.before_mask[by, bx] & ~removed[by, bx]
    idx = np.nonzero(near)[0]
    if len(idx) == 0:
        raise FitError(f"{name}: no correspondence lies within {s.corr_band_px:g} px of the "
                       "removed wool; nothing to fit the tear to")
    idx = idx[_thin(reg.before_xy[idx], s.max_correspondences)]
    band = dist <= s.pixel_band_px
    info = {"correspondences_total": int(len(reg.before_xy)), "correspondences_near_tear":
            int(near.sum()), "correspondences_used": int(len(idx)),
            "removed_px": int(removed.sum()), "band_px": int(band.sum())}
    return FitCase(name=name, before=before, before_mask=reg.before_mask.copy(),
                   after_mask=reg.after_mask.copy(), removed=removed,
                   before_xy=reg.before_xy[idx].copy(), after_xy=reg.after_xy[idx].copy(),
                   band=band, pull=the_pull, info=info)


def save_case(case: FitCase, path: str | Path) -> Path:
    """Write a case to one ``.npz`` (atomically); tasks load it by path."""
    path = Path(path)
    atomic_save_npz(
        path, format=np.array(CASE_FORMAT), name=np.array(case.name), before=case.before,
        before_mask=case.before_mask, after_mask=case.after_mask, removed=case.removed,
        before_xy=case.before_xy, after_xy=case.after_xy, band=case.band,
        pull=np.array(case.pull.model_dump_json()), info=np.array(json.dumps(case.info)))
    return path


@lru_cache(maxsize=4)
def _case_cached(path: str, mtime_ns: int, size: int) -> FitCase:
    try:
        with np.load(path, allow_pickle=False) as d:
            if "format" not in d.files or str(d["format"]) != CASE_FORMAT:
                raise ConfigError(f"{path} is not a woolview fit case ({CASE_FORMAT})")
            return FitCase(
                name=str(d["name"]), before=d["before"], before_mask=d["before_mask"].astype(bool),
                after_mask=d["after_mask"].astype(bool), removed=d["removed"].astype(bool),
                before_xy=d["before_xy"].astype(np.float64), after_xy=d["after_xy"].astype(np.float64),
                band=d["band"].astype(bool), pull=parse_pull(json.loads(str(d["pull"]))),
                info=json.loads(str(d["info"])))
    except ConfigError:
        raise
    except Exception as exc:  # a damaged or foreign file
        raise ConfigError(f"cannot read fit case {path}: {exc}") from None


def load_case(path: str | Path) -> FitCase:
    """A case written by :func:`save_case` (cached per file and modification)."""
    p = Path(path).resolve()
    if not p.is_file():
        raise ConfigError(f"fit case not found: {p}")
    st = p.stat()
    return _case_cached(str(p), st.st_mtime_ns, st.st_size)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---- the loss ------------------------------------------------------------------

def silhouette(positions_px: np.ndarray, shape: tuple[int, int], *, radius_px: float) -> np.ndarray:
    """``(H, W)`` bool: pixels within ``radius_px`` of a particle (the simulated fleece)."""
    import cv2

    h, w = shape
    p = np.asarray(positions_px, np.float64).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    ix = np.floor(p[:, 0]).astype(np.int64)
    iy = np.floor(p[:, 1]).astype(np.int64)
    ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    hit = np.zeros((h, w), np.uint8)
    hit[iy[ok], ix[ok]] = 1
    r = max(0, int(math.ceil(radius_px)))
    if r == 0:
        return hit.astype(bool)
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = ((xx * xx + yy * yy) <= radius_px * radius_px).astype(np.uint8)
    return cv2.dilate(hit, disc).astype(bool)


def score_simulation(result, case: FitCase, *, spacing_px: float, corr_weight: float = 1.0,
                     pixel_weight: float = 1.0, frame: int = -1) -> dict[str, float]:
    """The loss of one simulation on one case (thesis eqs. 5.2-5.4), normalised by the
    rest state.

    Parameters
    ----------
    result : SimulationResult
    case : FitCase
    spacing_px : float
        Particle spacing in px: each particle covers a disc of this radius in the
        silhouette, and it floors the correspondence reference at one spacing squared.
    corr_weight, pixel_weight : float
    frame : int

    Each correspondence follows its nearest particle at rest: the simulated after
    position is the before point moved as that particle moved.

    Returns
    -------
    dict
        ``loss`` = ``corr_weight * corr + pixel_weight * pixel``; ``corr`` =
        ``corr_mse_px2 / corr_ref_px2`` (eq. 5.3 over the rest state's); ``pixel`` =
        ``pixel_error / pixel_ref`` (eq. 5.4's 1 - agreement over the rest state's);
        the raw terms, ``corr_rmse_px`` and ``matches`` / ``band_px`` counts.
    """
    from scipy.spatial import cKDTree

    rest = result.rest_px
    final = result.positions_px(frame)
    out: dict[str, float] = {}
    _, idx = cKDTree(rest).query(case.before_xy, k=1)
    # G^2 of eq. 5.3: where the wool that started at the before point went, i.e. the
    # nearest particle's motion applied to the point (its offset from the particle,
    # up to half a spacing, is no error of the material)
    moved = case.before_xy + (final[idx] - rest[idx])
    mse = float(np.mean(np.sum((moved - case.after_xy) ** 2, axis=1)))
    ref = float(np.mean(np.sum((case.before_xy - case.after_xy) ** 2, axis=1)))
    ref = max(ref, spacing_px * spacing_px)
    out.update(corr_mse_px2=mse, corr_ref_px2=ref, corr_rmse_px=math.sqrt(mse), corr=mse / ref,
               matches=int(len(idx)))
    h, w = case.removed.shape
    rx = np.clip(rest[:, 0].astype(int), 0, w - 1)
    ry = np.clip(rest[:, 1].astype(int), 0, h - 1)
    kept = ~case.removed[ry, rx]  # removed wool is absent from the after photo
    band = case.band
    truth = case.after_mask[band]
    err = float(np.mean(silhouette(final[kept], (h, w), radius_px=spacing_px)[band] != truth))
    pref = float(np.mean(silhouette(rest[kept], (h, w), radius_px=spacing_px)[band] != truth))
    pref = max(pref, 1e-3)
    out.update(pixel_error=err, pixel_ref=pref, pixel_similarity=1.0 - err, pixel=err / pref,
               band_px=int(band.sum()))
    out["loss"] = corr_weight * out["corr"] + pixel_weight * out["pixel"]
    return out


# ---- one task: a candidate on a case --------------------------------------------

@lru_cache(maxsize=4)
def _body(case_path: str, mtime_ns: int, particles: int, clusters: int, seed: int,
          mm_per_px: float):
    case = load_case(case_path)
    return build_body(case.before, case.before_mask, particles=particles, n_clusters=clusters,
                      mm_per_px=mm_per_px, seed=seed)


def evaluate_candidate(task: dict) -> dict:
    """Simulate one candidate material on one case and score it (an executor task).

    ``task`` holds plain data: ``case`` (path), ``material`` and ``solver`` (dicts),
    ``particles``, ``clusters``, ``seed``, ``mm_per_px``, ``device``, ``corr_weight``,
    ``pixel_weight`` and ``key`` (returned as is).  A simulation that fails (blows
    up, leaves its grid, needs more substeps than ``solver.max_substeps``) is a
    result with ``ok`` False and ``loss`` :data:`PENALTY`, not an exception.
    """
    from .driver import simulate

    t0 = time.perf_counter()
    path = str(Path(task["case"]).resolve())
    case = load_case(path)
    body = _body(path, Path(path).stat().st_mtime_ns, int(task["particles"]), int(task["clusters"]),
                 int(task["seed"]), float(task["mm_per_px"]))
    material = MaterialParams(**task["material"])
    solver = SolverSettings(**task["solver"])
    base = {"key": task.get("key"), "case": case.name}
    try:
        res = simulate(body, case.pull, material=material, solver=solver, frames=1,
                       device=task.get("device", "cpu"), cancel=current_cancel())
    except (SimulationError, ConfigError) as exc:
        return {**base, "ok": False, "loss": PENALTY, "error": str(exc),
                "seconds": round(time.perf_counter() - t0, 3)}
    terms = score_simulation(res, case, spacing_px=body.spacing / body.m_per_px,
                             corr_weight=float(task.get("corr_weight", 1.0)),
                             pixel_weight=float(task.get("pixel_weight", 1.0)))
    return {**base, "ok": True, **terms, "substeps": int(res.substeps),
            "device": res.info["device"], "particles": int(len(body)),
            "damage_mean": float(res.damage[-1].mean()),
            "torn_fraction": float(np.mean(res.damage[-1] > 0.5)),
            "sim_seconds": float(res.info["run_seconds"]),
            "seconds": round(time.perf_counter() - t0, 3)}


# ---- the fit ---------------------------------------------------------------------

@dataclass
class FitResult:
    """What :func:`fit_material` found.

    Attributes
    ----------
    material : MaterialParams
        The best candidate evaluated (lowest loss), not the CMA-ES mean.
    loss : float
    best : dict
        Its record: generation, index, ``x`` (normalised), parameters, per-case terms.
    start : dict or None
        The start material's record (generation 0).
    generations : list of dict
        Per generation: candidates with their losses, the CMA-ES mean and sigma after it.
    settings : FitSettings
    state : dict
        The whole state file's content.
    """

    material: MaterialParams
    loss: float
    best: dict
    start: dict | None
    generations: list[dict]
    settings: FitSettings
    state: dict

    def params(self) -> SimulationParams:
        """The best material with the solver settings it was fitted with (``--params``)."""
        return SimulationParams(material=self.material, solver=self.settings.solver)

    def history_rows(self) -> list[dict]:
        """One row per evaluated candidate (for CSV and the figure)."""
        rows = []
        recs = ([self.start] if self.start else []) + [c for g in self.generations
                                                        for c in g["candidates"]]
        for c in recs:
            if c.get("loss") is None:
                continue
            row = {"generation": c["generation"], "candidate": c["index"], "loss": c["loss"],
                   "ok": c["ok"], **{k: c["params"][k] for k in c["params"]}}
            for key in ("corr", "pixel", "corr_rmse_px", "pixel_error", "seconds"):
                row[key] = c.get(key)
            rows.append(row)
        return rows


class _Rng:
    """The normal deviates of CMA-ES from its own generator, not numpy's global one
    (tasks run in this process may draw from that one)."""

    def __init__(self, seed: int) -> None:
        self.state = np.random.RandomState(seed)

    def __call__(self, *shape: int) -> np.ndarray:
        return self.state.standard_normal(shape)


def _new_es(settings: FitSettings):
    import cma
    import tempfile

    space = settings.space
    x0 = unit_from_material(settings.start, space)
    opts = {
        "popsize": settings.popsize,
        "bounds": [0.0, 1.0],
        "seed": float("nan"),  # "do nothing": the deviates come from _Rng
        "randn": _Rng(settings.seed + 1),
        "verbose": -9,
        "verb_log": 0,
        "verb_disp": 0,
        "verb_filenameprefix": str(Path(tempfile.gettempdir()) / "woolview-cma-never-written-"),
        "maxiter": 10**9,
        "tolfun": 0.0, "tolfunhist": 0.0, "tolx": 0.0, "tolstagnation": 10**9,
        "tolflatfitness": 10**9,
    }
    if len(space) == 1:
        # cma's cap of the std at a third of the bound range fails in 1-D (its
        # per-coordinate scaling is not set up there); the bounds still hold
        opts["maxstd"] = float("inf")
    return cma.CMAEvolutionStrategy(list(x0), settings.sigma0, opts)


def _candidate_record(generation: int, index: int, x: np.ndarray, settings: FitSettings) -> dict:
    m = material_from_unit(x, settings.space, settings.start)
    return {"generation": generation, "index": index, "x": [float(v) for v in x],
            "params": {r.name: getattr(m, r.name) for r in settings.space},
            "cases": {}, "loss": None, "ok": None}


def _finish_candidate(rec: dict, cases: list[str]) -> None:
    terms = [rec["cases"][c] for c in cases]
    rec["ok"] = all(t["ok"] for t in terms)
    rec["loss"] = float(np.mean([t["loss"] for t in terms]))
    okt = [t for t in terms if t["ok"]]
    for key in ("corr", "pixel", "corr_rmse_px", "pixel_error"):
        rec[key] = float(np.mean([t[key] for t in okt])) if okt else None
    rec["seconds"] = float(sum(t.get("seconds", 0.0) for t in terms))


def _read_state(path: Path) -> dict:
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FitError(f"the fit state {path} is damaged ({exc}); remove it to start again") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise FitError(f"{path} is not a woolview material-fit state ({STATE_FORMAT})")
    return state


def fit_material(
    cases: list[str | Path],
    settings: FitSettings | None = None,
    *,
    state_path: str | Path | None = None,
    executor: Executor | None = None,
    device: str = "cpu",
    progress: ProgressCallback | None = None,
    on_candidate: Callable[[dict], None] | None = None,
    cancel: CancelArg = None,
) -> FitResult:
    """Fit the material by CMA-ES so that simulated pulls look like the real ones.

    Parameters
    ----------
    cases : list of path
        Case files (:func:`save_case`); a candidate's loss is the mean over them.
    settings : FitSettings, optional
    state_path : path, optional
        JSON state, written atomically after every finished task. If it exists, the
        fit resumes from it (it must be of the same settings and cases; more
        ``generations`` continue a finished fit). None: nothing is written.
    executor : Executor, optional
        Runs one task per candidate and case (default: this process, one at a time).
    device : {"cpu", "cuda", "cuda:N"}
        Where each simulation runs. With ``cuda`` and an executor that is not in
        this process and offers GPUs, each task asks for the worker resource
        ``GPU=1`` (one candidate per GPU).
    progress : callable(stage, fraction), optional
        ``("fit", fraction of all tasks done)``.
    on_candidate : callable(record), optional
        Called when a candidate's every case is scored (and for those taken from
        the state), with its record (generation, index, params, loss, terms).
    cancel : CancelToken or callable, optional
        Checked between tasks (and inside them in this process); raises
        :class:`~woolview.core.errors.Cancelled`. What finished is in the state file.

    Returns
    -------
    FitResult

    Raises
    ------
    FitError
        A state file of another fit, or every task of the first round failed.
    Cancelled
    """
    s = settings or FitSettings()
    if not cases:
        raise ConfigError("a material fit needs at least one case")
    case_paths = [Path(c).resolve() for c in cases]
    names = []
    for p in case_paths:
        names.append(load_case(p).name)
    if len(set(names)) != len(names):
        raise ConfigError(f"two cases have the same name: {names}")
    hashes = {n: _sha256(p) for n, p in zip(names, case_paths)}
    executor = executor or SerialExecutor()
    state_file = Path(state_path) if state_path is not None else None

    fresh = {"format": STATE_FORMAT, "settings": s.fingerprint(), "generations_asked": s.generations,
             "cases": hashes, "start": None, "generations": [], "cma": _cma_version()}
    state = fresh
    if state_file is not None and state_file.exists():
        state = _read_state(state_file)
        if state.get("settings") != s.fingerprint():
            raise FitError(f"{state_file} is the state of a fit with other settings; remove it "
                           "(or give the same settings) to start again")
        if state.get("cases") != hashes:
            raise FitError(f"{state_file} is the state of a fit on other cases; remove it to "
                           "start again")
        state["generations_asked"] = s.generations

    solver = s.fit_solver().model_dump(mode="json")
    # one candidate per GPU: on a cluster whose workers offer GPUs, each task takes one
    gpu = {"GPU": 1}
    resources = gpu if (device.startswith("cuda") and not executor.in_process
                        and executor.offers(gpu)) else None
    # a GPU-bound worker sees its one GPU as cuda:0, whatever "cuda:N" was asked for
    task_device = "cuda" if resources else device
    n_cases = len(names)
    total = (int(s.evaluate_start) + s.generations * s.popsize) * n_cases
    done = [sum(len(c["cases"]) for g in state["generations"][:s.generations]
                for c in g["candidates"])
            + (len(state["start"]["cases"]) if state.get("start") else 0)]

    t_run = time.perf_counter()
    wall_before = float(state.get("wall_seconds", 0.0))

    def save() -> None:
        # wall time over every run of this fit (a resumed fit adds its own)
        state["wall_seconds"] = round(wall_before + time.perf_counter() - t_run, 3)
        if state_file is not None:
            atomic_write_json(state_file, state)

    def task_of(rec: dict, case_index: int) -> dict:
        m = material_from_unit(rec["x"], s.space, s.start)
        return {"case": str(case_paths[case_index]), "material": m.model_dump(mode="json"),
                "solver": solver, "particles": s.particles, "clusters": s.clusters,
                "seed": s.seed, "mm_per_px": s.mm_per_px, "device": task_device,
                "corr_weight": s.corr_weight, "pixel_weight": s.pixel_weight,
                "key": [rec["generation"], rec["index"], names[case_index]]}

    succeeded = [any(c.get("ok") for c in ([state["start"]] if state.get("start") else []) +
                     [c for g in state["generations"] for c in g["candidates"]])]

    def run(records: list[dict]) -> None:
        """Evaluate every (candidate, case) of ``records`` not yet in the state."""
        todo = [task_of(r, j) for r in records for j in range(n_cases)
                if names[j] not in r["cases"]]
        by_key = {(r["generation"], r["index"]): r for r in records}
        for task, got in executor.map_unordered(
                evaluate_candidate, todo, resources=resources, cancel=cancel,
                label=lambda t: f"g{t['key'][0]}c{t['key'][1]}-{t['key'][2]}"):
            g, k, case_name = task["key"]
            if isinstance(got, BaseException):
                got = {"key": task["key"], "case": case_name, "ok": False, "loss": PENALTY,
                       "error": failure_message(got)}
            rec = by_key[(g, k)]
            rec["cases"][case_name] = got
            done[0] += 1
            if len(rec["cases"]) == n_cases:
                _finish_candidate(rec, names)
                if on_candidate is not None:
                    on_candidate(rec)
            save()
            report(progress, "fit", done[0] / max(total, 1))
        if todo and not succeeded[0]:
            if not any(r["ok"] for r in records):
                # the first candidates tried all failed: the cases cannot be simulated
                errors = sorted({t.get("error", "?") for r in records for t in r["cases"].values()})
                raise FitError("no candidate could be simulated: " + "; ".join(errors[:3]))
            succeeded[0] = True

    check_cancel(cancel)
    report(progress, "fit", done[0] / max(total, 1))
    if s.evaluate_start:
        if state.get("start") is None:
            state["start"] = _candidate_record(0, 0, unit_from_material(s.start, s.space), s)
        start = state["start"]
        if start["loss"] is not None and on_candidate is not None:
            on_candidate(start)
        run([start])

    es = _new_es(s)
    for g in range(1, s.generations + 1):
        check_cancel(cancel)
        asked = np.asarray(es.ask(), np.float64)
        if g <= len(state["generations"]):
            gen = state["generations"][g - 1]
            logged = np.asarray([c["x"] for c in gen["candidates"]], np.float64)
            if logged.shape != asked.shape or not np.array_equal(logged, asked):
                raise FitError(
                    f"generation {g} of the state does not replay (CMA-ES drew other candidates: "
                    f"cma {_cma_version()} now, {state.get('cma')} when it was written); remove "
                    "the state to start again")
            for c in gen["candidates"]:
                if c["loss"] is not None and on_candidate is not None:
                    on_candidate(c)
        else:
            gen = {"generation": g, "candidates": [_candidate_record(g, k, x, s)
                                                   for k, x in enumerate(asked)]}
            state["generations"].append(gen)
            save()
        run(gen["candidates"])
        es.tell(list(asked), [c["loss"] for c in gen["candidates"]])
        gen["mean"] = [float(v) for v in es.mean]
        gen["sigma"] = float(es.sigma)
        gen["best_loss"] = min(c["loss"] for c in gen["candidates"])
        save()

    considered = ([state["start"]] if s.evaluate_start and state.get("start") else []) + [
        c for gen in state["generations"][:s.generations] for c in gen["candidates"]]
    best = min(considered, key=lambda c: (c["loss"], c["generation"], c["index"]))
    state["best"] = {k: best[k] for k in ("generation", "index", "x", "params", "loss")}
    save()
    report(progress, "fit", 1.0)
    return FitResult(material=material_from_unit(best["x"], s.space, s.start), loss=best["loss"],
                     best=best, start=state.get("start") if s.evaluate_start else None,
                     generations=state["generations"][:s.generations], settings=s, state=state)


def _cma_version() -> str:
    import cma

    return str(getattr(cma, "__version__", "?")).split()[0]


# ---- the figure ------------------------------------------------------------------

def plot_history(result: FitResult, path: str | Path) -> Path:
    """Loss history as thesis fig. 5.6: per generation the best candidate's
    correspondence RMSE (px, blue) and pixel difference ratio (1 - agreement in the
    band, orange), every candidate's loss as dots, the start material at generation 0."""
    import io

    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from ..core.atomic import atomic_write_bytes

    path = Path(path)
    recs = ([result.start] if result.start else []) + [c for g in result.generations
                                                        for c in g["candidates"]]
    recs = [r for r in recs if r.get("loss") is not None]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.2))
    gens = sorted({r["generation"] for r in recs})
    best_by_gen = [min((r for r in recs if r["generation"] == g), key=lambda r: r["loss"])
                   for g in gens]
    ok = [r for r in recs if r["ok"]]
    ax0.scatter([r["generation"] for r in ok], [r["loss"] for r in ok], s=14, c="0.6",
                label="candidates")
    failed = [r for r in recs if not r["ok"]]
    if failed:
        low = min([r["loss"] for r in ok], default=1.0)
        ax0.scatter([r["generation"] for r in failed], [low] * len(failed), marker="x", c="r",
                    s=20, label=f"failed ({len(failed)}, not to scale)")
    running = np.minimum.accumulate([b["loss"] for b in best_by_gen])
    ax0.plot(gens, running, "k-o", ms=4, label="best so far")
    losses = [r["loss"] for r in ok]
    if losses and min(losses) > 0 and max(losses) / min(losses) > 20:
        ax0.set_yscale("log")
    ax0.set_xlabel("generation (0: start material)")
    ax0.set_ylabel("loss = E_corr/ref + E_pixel/ref  (rest state: 2)")
    ax0.set_title("Material fit: loss per candidate")
    ax0.legend(fontsize=8)
    bg = [b for b in best_by_gen if b["ok"]]
    ax1.plot([b["generation"] for b in bg], [b["corr_rmse_px"] for b in bg], "o-",
             color="tab:blue", label="correspondence RMSE (eq. 5.3), px")
    ax1.set_xlabel("generation")
    ax1.set_ylabel("correspondence RMSE, px", color="tab:blue")
    ax2 = ax1.twinx()
    ax2.plot([b["generation"] for b in bg], [b["pixel_error"] for b in bg], "s-",
             color="tab:orange", label="pixel difference ratio (1 - eq. 5.4 agreement)")
    ax2.set_ylabel("pixel difference ratio in the tear band", color="tab:orange")
    ax1.set_title("Best candidate of each generation (cf. thesis fig. 5.6)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path
