"""Registration configuration: one pydantic model per stage, plus named presets.

Every number is validated where it is declared: floats must be finite (no NaN or
infinity, from Python or from a JSON ``Infinity``), integers fit the C ints the
OpenCV calls take, and the weights of the deformation stay in a range where
its linear systems stay well-posed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from .errors import ConfigError


INT32_MAX = 2**31 - 1
"""Largest seed (and count) accepted: OpenCV's ``setRNGSeed`` and detectors take a C int."""
MAX_HANDLE_WEIGHT = 1e6
"""Largest ARAP soft-handle weight ``mu``. With origin and row weights of at most
:data:`MAX_ORIGIN_WEIGHT`, the strongest handle term is below 1e12 times the
rigidity term, where the sparse factorisation stays non-singular in float64
(1e308 overflowed to a singular factor)."""
MAX_ORIGIN_WEIGHT = 1e3
"""Largest weight of a correspondence origin (``deform.origin_weights``)."""
MAX_CONFIG_BYTES = 16 << 20
"""Largest configuration file read (one is about 3 KB)."""


class _Stage(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class SegmentConfig(_Stage):
    background: Literal["auto", "dark", "blue"] = "auto"
    scale: float = Field(0.25, gt=0.02, le=1.0, description="working resolution factor")
    edge_band: float = Field(
        6.0, ge=0.0, le=64.0,
        description="half width of the band in which the edge is placed at full resolution, "
                    "px (0: the working-resolution edge)")


class FeatureConfig(_Stage):
    detector: Literal["sift", "kaze", "akaze", "orb", "brisk"] = "sift"
    detect_size: int = Field(
        1280, ge=0, le=65536,
        description="detect on the image resized to this long side, px (0: native)"
    )
    max_features: int = Field(
        0, ge=0, le=10_000_000, description="strongest keypoints kept per image (0: all)"
    )
    ratio: float = Field(0.8, gt=0.0, le=1.0, description="Lowe ratio")
    mutual: bool = False
    matcher: Literal["auto", "exact", "flann"] = Field(
        "auto", description="nearest descriptors: exact, FLANN's approximate kd-trees, or "
                            "auto (exact up to 2e8 descriptor pairs)")


class FilterConfig(_Stage):
    method: Literal["none", "ransac", "arap"] = "arap"
    k: int = Field(8, ge=2, le=64, description="ARAP filter graph neighbours")
    tau: float = Field(0.5, gt=0.0, description="ARAP filter residual threshold (eq. 3.2)")
    pruned_rounds: int = Field(
        0, ge=0, le=8, description="ARAP filter: times the pruned matches are filtered again "
        "on their own and the survivors kept (a flap that slid as a whole; 0: off)")
    pruned_reach: float = Field(
        24.0, ge=0.0, le=1e6, description="ARAP filter: the pruned rounds judge a pruned "
        "match only when its k nearest pruned matches lie within this many times the median "
        "distance from a match to its k-th nearest match (a few wrong matches scattered over "
        "the fleece are no group; 0: at any distance)")
    ransac_model: Literal["affine", "similarity"] = "affine"
    ransac_threshold: float = Field(8.0, gt=0.0, description="RANSAC reprojection px")
    min_matches: int = Field(10, ge=3, le=INT32_MAX, description="fewer kept matches is an error")


class DeformConfig(_Stage):
    method: Literal["none", "rigid", "similarity", "affine", "tps", "arap", "ed"] = "arap"
    mesh_spacing: int = Field(16, ge=4, le=256, description="ARAP mesh lattice px")
    handle_weight: float = Field(
        10.0, gt=0.0, le=MAX_HANDLE_WEIGHT, description="ARAP soft-handle weight"
    )
    allow_scale: bool = Field(False, description="ARAP cells may scale (as-similar-as-possible)")
    tear_stretch_px: float = Field(
        40.0, ge=0.0, le=4096.0,
        description="ARAP cells this close to the removed wool of a first fit may stretch and "
                    "shear (as-affine-as-possible) in a second fit, px (0: one rigid fit)")
    unsure_spline: bool = Field(
        False, description="where the fit is unsure (confidence below 0.5), the map follows a "
                           "local thin-plate spline through the correspondences")
    tear_gap_stretch: float = Field(
        1.0, ge=1.0, le=4.0,
        description="within tear_gap_band_px of the removed wool, a point further than "
                    "tear_gap_support_px from every correspondence is carried this many times "
                    "as far from where its nearest correspondence went (1: off)")
    tear_gap_support_px: float = Field(
        16.0, ge=0.0, le=1024.0, description="a correspondence this close holds the wool, px")
    tear_gap_band_px: float = Field(
        250.0, ge=0.0, le=4096.0, description="the stretch applies this close to removed wool, px")
    tear_gap_spread_px: float = Field(
        0.0, ge=0.0, le=1024.0,
        description="wool this close inwards of wool the stretch would carry off the after "
                    "fleece gives up as much of its stretch, px (0: only that wool)")
    iterations: int = Field(100, ge=1, le=1000, description="max local-global / Gauss-Newton iterations")
    tol: float = Field(0.05, gt=0.0, description="ARAP stop: largest vertex step, px")
    tps_smoothing: float = Field(10.0, ge=0.0, le=1e12)
    ed_node_spacing: float = Field(
        60.0, gt=1.0, le=2048.0, description="Embedded Deformation node grid pitch, px"
    )
    ed_w_rot: float = Field(10.0, ge=0.0, le=1e12)
    ed_w_reg: float = Field(1.0, ge=0.0, le=1e12)
    origin_weights: dict[Literal["sparse", "dense", "physics", "manual"], float] = Field(
        default_factory=lambda: {"sparse": 1.0, "dense": 1.0, "physics": 1.0, "manual": 1.0},
        description="weight of a correspondence by its origin, multiplying its own weight",
    )
    support_origins: list[Literal["sparse", "dense", "physics", "manual"]] = Field(
        default_factory=lambda: ["sparse", "dense", "manual"],
        description="origins whose correspondences hold the wool where they lie: the unsure "
                    "spline runs through them, the gaps' stretch starts from them and the "
                    "confidence counts them (the simulation's are a model's, not the photos')",
    )

    @field_validator("origin_weights")
    @classmethod
    def _finite_weights(cls, v: dict[str, float]) -> dict[str, float]:
        bad = {k: w for k, w in v.items()
               if not (math.isfinite(w) and 0 <= w <= MAX_ORIGIN_WEIGHT)}
        if bad:
            raise ValueError(f"origin weights must be finite, in [0, {MAX_ORIGIN_WEIGHT:g}], "
                             f"got {bad}")
        return {"sparse": 1.0, "dense": 1.0, "physics": 1.0, "manual": 1.0, **v}


class DenseConfig(_Stage):
    """Sparse-to-dense growth (thesis sections 4.3-4.5).

    Lengths are in pixels of the images given to :func:`woolview.dense.densify`
    (the defaults suit the rig's full 2464 x 1028 resolution).
    """

    grid_step: int = Field(10, ge=2, le=128, description="dense grid spacing in the before image")
    cover_radius: float = Field(
        16.0, ge=0.0, description="a grid point this close to a sparse inlier is already covered"
    )
    bin_size: int = Field(
        8, ge=2, le=64, description="SIFT cell width; the descriptor patch is 4 x bin_size"
    )
    search_radius: int = Field(
        32, ge=1, le=256, description="half-width of the after-image search window around the prediction"
    )
    search_step: int = Field(4, ge=1, le=16, description="spacing of the window positions")
    refine: bool = Field(True, description="re-search each kept candidate at 1 px spacing")
    candidates: int = Field(3, ge=1, le=16, description="best window positions kept per point")
    turn_deg: float = Field(
        10.0, ge=0.0, le=180.0, description="a point whose k nearest inliers turned by more "
        "than this many degrees (by a rigid fit that holds them within 2 px RMS) is "
        "described turned with them (wool that rotated between the photos); 180: always "
        "upright")
    k: int = Field(5, ge=2, le=32, description="inlier neighbours of the geometric input (eq. 4.3)")
    threshold: float = Field(0.75, gt=0.0, lt=1.0, description="MLP inlier probability to accept")
    batch_size: int = Field(300, ge=1, le=10_000_000,
                            description="grid points classified per growth step")
    refit_every: int = Field(
        400, ge=0, le=INT32_MAX, description="with predict='deformation': re-fit the deformation after this "
        "many accepted matches (0: only at the end)"
    )
    retries: int = Field(
        1, ge=0, le=8, description="re-classify a rejected point once its nearest inlier came closer"
    )
    max_gap: float = Field(
        200.0, gt=0.0, description="points farther than this from every inlier are never grown to"
    )
    predict: Literal["neighbours", "deformation"] = Field(
        "neighbours", description="where the search window is centred: the rigid fit of the k "
        "nearest inliers (follows the growing set at once) or the current ARAP deformation "
        "(re-fitted every refit_every accepted matches)"
    )
    max_points: int = Field(
        20000, ge=1, le=10_000_000, description="grid points at most (the grid is thinned above it)"
    )
    min_edge_distance: float = Field(
        0.0, ge=0.0, description="drop candidates closer than this to the after-fleece border"
    )
    post_filter_tau: float = Field(
        0.5, ge=0.0, description="ARAP rigidity filter (eq. 3.2) over sparse + added matches "
        "after the growth, and over the wide seed search's candidates; added matches it prunes are "
        "dropped (0: off)"
    )
    post_filter_k: int = Field(8, ge=2, le=64, description="graph neighbours of that filter")
    filter_every: int = Field(
        0, ge=0, le=INT32_MAX, description="also run that filter during the growth after this many accepted "
        "matches, so that pruned ones stop serving as neighbours (0: only at the end)"
    )
    seed_rounds: int = Field(
        1, ge=0, le=8, description="rounds of wide-search seeding for the points the growth "
        "left (flaps that slid or tore loose), each followed by more growth (0: off)"
    )
    seed_spacing: float = Field(20.0, gt=0.0, description="at most one seed point per cell of this size")
    seed_radius: int = Field(320, ge=1, le=512, description="half-width of the seed search window")
    seed_step: int = Field(8, ge=1, le=32, description="spacing of the seed window positions")
    seed_bin_size: int | None = Field(
        None, ge=2, le=64, description="SIFT cell width of the seed search's descriptors "
        "(None: bin_size, whose descriptors are then reused)"
    )
    seed_ratio: float = Field(
        0.9, gt=0.0, le=1.0, description="seed ratio test: best over second-best distance"
    )
    growth_ratio: float = Field(
        1.0, gt=0.0, le=1.0, description="growth ratio test: a grown match's descriptor "
        "distance over the lowest of the window's other candidates must stay below this "
        "(1: off)"
    )
    seed_threshold: float = Field(
        0.5, ge=0.0, lt=1.0, description="MLP probability a seed needs against its fellow seeds"
    )
    taken_px: float = Field(
        48.0, ge=0.0, le=1024.0, description="a wide seed, and after the growth an added "
        "match, is dropped when the 8 correspondences nearest to its after place all lie "
        "within this distance of it and all come from before wool more than twice this far "
        "from its own: that after wool is taken (0: off)"
    )
    arap_iterations: int = Field(60, ge=1, le=1000, description="local-global iterations per re-fit")
    arap_tol: float = Field(0.05, gt=0.0, description="ARAP re-fit stop: largest vertex step")
    model_path: Path | None = Field(
        None, description="trained classifier (.npz written by train-dense); None: the one "
        "shipped inside the package (kept out of saved configurations, which stay portable)"
    )


class PhysicsConfig(_Stage):
    """Physics correspondences from a simulated pull (thesis ch. 5, fig. 5.1).

    Experimental: on the shared fleeces held out from the material fit they leave the
    marker error at the torn edge where ``dense`` has it (docs/physics.md).

    The defaults are those the shipped material was fitted with (particles, pull
    speed, fibre clusters): a material is fitted at one resolution and pull speed and
    behaves differently at others.
    """

    particles: int = Field(10_000, ge=100, le=5_000_000, description="particles in the fleece")
    device: str = Field(
        "cpu", pattern=r"^(cpu|cuda(:\d+)?)$", description="Warp device: cpu, cuda or cuda:N")
    material_path: Path | None = Field(
        None, description="fitted material (a woolview fit-material output); None: the one "
        "shipped inside the package")
    pull_speed: float = Field(0.3, gt=0.0, le=10.0, description="gripper speed of the inferred pull, m/s")
    pull_model: Literal["region", "point"] = Field(
        "region", description="hold the whole removed piece (region) or one disc per removed "
        "region (point)")
    pull_order: Literal["together", "in_turn"] = Field(
        "together", description="pull the removed pieces of the inferred pull all at once "
        "(together) or one after the other, each let go before the next (in_turn)")
    clusters: int = Field(800, ge=1, le=100_000, description="SLIC fibre clusters")
    band_px: float = Field(
        120.0, gt=0.0, le=10_000.0, description="only particles this close to the removed wool are used")
    max_damage: float = Field(0.3, ge=0.0, le=1.0, description="more damaged (torn) particles are left out")
    min_stretch: float = Field(
        0.05, ge=0.0, le=10.0, description="local principal stretch must exceed 1 + this")
    gap_px: float = Field(
        15.0, ge=0.0, le=10_000.0, description="a particle with a sparse or dense match this close is left out")
    spacing_px: float = Field(
        15.0, gt=0.0, le=10_000.0, description="at most one physics correspondence per cell of this size")
    anchor_k: int = Field(
        8, ge=0, le=256, description="anchor the simulated motion to this many nearest matches (0: raw)")
    max_travel: float = Field(
        0.5, gt=0.0, le=1.0, description="particles moved further than this share of the grippers' "
        "travel went with the torn piece and are left out")
    weight: float = Field(
        1.0, ge=0.0, le=MAX_ORIGIN_WEIGHT, description="weight of each physics correspondence")


class RefineConfig(_Stage):
    """Photometric refinement after the deformation (coarse to fine).

    The registration takes the large motion; a dense optical flow (OpenCV DIS) between
    the before photo and the after photo warped onto it takes the last pixels. Only
    kept wool whose forward and backward flows agree is used, and every
    ``spacing``-th pixel of it becomes a correspondence (origin ``dense``) that joins
    the fit, so removed wool is never filled in and the map stays the deformation's.
    Lengths are in full-resolution pixels.
    """

    preset: Literal["ultrafast", "fast", "medium"] = Field(
        "medium", description="OpenCV DIS optical flow preset")
    scale: float = Field(
        0.5, ge=0.1, le=1.0, description="the flow is computed on the photos resized by this")
    consistency_px: float = Field(
        1.5, gt=0.0, le=100.0, description="largest forward-backward flow disagreement kept, px")
    margin_px: int = Field(
        5, ge=0, le=256, description="kept wool this close to removed wool or the fleece edge "
        "is left out")
    removed_margin_px: int = Field(
        24, ge=0, le=1024, description="kept wool this close to removed wool is left out: "
        "the flow across the tear, where the before photo has wool and the after photo "
        "none, drags the wool beside it back from the tear")
    spacing: int = Field(16, ge=2, le=512, description="one correspondence per cell of this size, px")
    weight: float = Field(
        1.0, ge=0.0, le=MAX_ORIGIN_WEIGHT, description="weight of each refinement correspondence")
    passes: int = Field(
        1, ge=1, le=4, description="refinement passes: each later one re-fits the deformation "
        "with the previous pass's correspondences, warps again and measures the flow again "
        "(only the last pass's correspondences are kept)")


class SkirtingConfig(_Stage):
    min_area: int = Field(200, ge=0, le=INT32_MAX, description="smallest removed region kept, px")
    smooth_radius: int = Field(3, ge=0, le=256, description="smoothing of the removed mask, px")
    edge_margin: float = Field(2.0, ge=0.0, le=1000.0, description="px")
    beyond_frame: Literal["edge", "kept"] = Field(
        "edge", description="wool the map puts beyond the after photo's frame: removed where "
        "the after photo shows background at that edge of the frame, kept where the after "
        "fleece reaches it (edge), or always kept (kept)")


class RegistrationConfig(_Stage):
    """Everything :func:`woolview.pipeline.register` needs to know."""

    preset: str = "sparse"
    segment: SegmentConfig = SegmentConfig()
    features: FeatureConfig = FeatureConfig()
    filter: FilterConfig = FilterConfig()
    deform: DeformConfig = DeformConfig()
    skirting: SkirtingConfig = SkirtingConfig()
    densify: bool = Field(False, description="grow dense matches to the edge (thesis ch. 4)")
    dense: DenseConfig = DenseConfig()
    simulate: bool = Field(
        False, description="add physics correspondences from a simulated pull (thesis ch. 5)")
    physics: PhysicsConfig = PhysicsConfig()
    refine: bool = Field(
        False, description="photometric refinement after the deformation: a consistent "
        "optical flow between the before photo and the warped after photo adds "
        "correspondences, then the deformation is fitted again")
    flow: RefineConfig = RefineConfig()
    seed: int = Field(
        0, ge=0, le=INT32_MAX,
        description="seeds FLANN (features.matcher=flann, or auto above its exact limit), "
                    "RANSAC and TPS thinning (a C int)"
    )

    @model_validator(mode="after")
    def _dense_needs_a_model(self) -> "RegistrationConfig":
        if self.densify and self.deform.method == "none":
            raise ValueError("the dense stage grows matches for a deformation model: "
                             "densify needs deform.method other than 'none'")
        if self.refine and self.deform.method == "none":
            raise ValueError("the refinement corrects a deformation: refine needs "
                             "deform.method other than 'none'")
        if self.simulate and self.deform.method == "none":
            raise ValueError("the physics stage adds matches for a deformation model: "
                             "simulate needs deform.method other than 'none'")
        return self

    def with_overrides(self, overrides: dict[str, Any]) -> "RegistrationConfig":
        """A copy with dotted-key overrides, e.g. ``{"deform.method": "tps"}``."""
        data = self.model_dump()
        for key, value in overrides.items():
            _set_dotted(data, key, value)
        return _validate(data)

    def to_json(self) -> str:
        return self.model_dump_json(indent=2)


_SECTIONS = frozenset(name for name, f in RegistrationConfig.model_fields.items()
                      if isinstance(f.default, _Stage))
"""The stage sections of a configuration (``segment``, ``features``, ...)."""

_SPARSE: dict[str, Any] = {
    "filter.method": "arap",
    "filter.k": 5,
    "filter.pruned_rounds": 1,
    "deform.method": "arap",
    "deform.unsure_spline": True,
}

_DENSE: dict[str, Any] = {
    "filter.method": "arap",
    "deform.method": "arap",
    "deform.unsure_spline": True,
    "deform.tear_gap_stretch": 2.0,
    "deform.tear_gap_spread_px": 16.0,
    "densify": True,
    "dense.growth_ratio": 0.9,
    "refine": True,
    "flow.passes": 2,
}

PRESETS: dict[str, dict[str, Any]] = {
    "rigid": {
        "filter.method": "ransac",
        "deform.method": "affine",
    },
    "sparse": _SPARSE,
    "flow": {**_SPARSE, "refine": True, "deform.tear_gap_stretch": 1.5,
             "deform.tear_gap_spread_px": 16.0},
    "dense": _DENSE,
    "physics": {**_DENSE, "simulate": True},
}
"""Named variants (the thesis's, and ``flow``): ``rigid`` = SIFT + RANSAC + affine;
``sparse`` = SIFT + ARAP filter + ARAP deformation (chapter 3 with the section 4.6
deformation), the filter judging each match by its 5 nearest matches (8 in ``dense`` and
``physics``) and run once more over the matches it pruned that lie near one another
(:func:`woolview.filtering.refilter_pruned`),
and where the fit is unsure the map follows a local spline through the matches
(:mod:`woolview.deform.spline_blend`; in ``flow``, ``dense`` and ``physics`` too);
``flow`` = ``sparse`` + the photometric refinement in one pass (:class:`RefineConfig`),
the wool in the gaps beside the tear stretched on by 1.5;
``dense`` = SIFT + ARAP filter (one round) + ARAP deformation + the sparse-to-dense
growth of chapter 4, taking a grown match only where no other place of its search window
looks nearly as alike (``dense.growth_ratio`` 0.9), + the photometric refinement in two
passes (:class:`RefineConfig`), the wool in the gaps beside the tear stretched on by 2
(:mod:`woolview.deform.gap_stretch`);
``physics`` =
``dense`` + correspondences from the simulated pull of chapter 5 (experimental:
see docs/physics.md)."""


def _set_dotted(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        if p not in node or not isinstance(node[p], dict):
            raise ConfigError(f"unknown configuration section {p!r} in {key!r}")
        node = node[p]
    if parts[-1] not in node:
        raise ConfigError(f"unknown configuration key {key!r}")
    node[parts[-1]] = value


def _validate(data: dict) -> RegistrationConfig:
    try:
        return RegistrationConfig.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"])
        msg = str(first["msg"]).removeprefix("Value error, ")
        raise ConfigError(f"invalid configuration {where}: {msg}" if where
                          else f"invalid configuration: {msg}") from None


def preset(name: str, **overrides: Any) -> RegistrationConfig:
    """The configuration of a named preset, with optional dotted-key overrides.

    ``overrides`` keys use ``__`` for the dot: ``preset("sparse", deform__method="ed")``.
    """
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    cfg = RegistrationConfig(preset=name).with_overrides(PRESETS[name])
    if overrides:
        cfg = cfg.with_overrides({k.replace("__", "."): v for k, v in overrides.items()})
    return cfg


def as_config(config: RegistrationConfig | str | None, default: str = "sparse"
              ) -> RegistrationConfig:
    """``config`` itself, the preset it names, or the ``default`` preset for None."""
    if config is None:
        return preset(default)
    if isinstance(config, str):
        return preset(config)
    return config


def load_config(path: str | Path, preset_name: str | None = None) -> RegistrationConfig:
    """Read a configuration JSON file.

    The file may hold a whole configuration (as :meth:`RegistrationConfig.to_json`
    writes it) or only some of it, e.g. ``{"dense": {"model_path": "m.npz"}}``: what it
    leaves out comes from its preset, the file's ``"preset"`` or else ``preset_name``
    (``"sparse"`` when neither is given). A file whose ``"preset"`` names no known preset
    is read as it is, the field defaults filling what it leaves out.

    Raises
    ------
    ConfigError
        The file is missing, unreadable or not a valid configuration, or it names another
        preset than ``preset_name``.
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"configuration file {path} is a folder; give a .json file")
    if path.exists() and not path.is_file():
        raise ConfigError(f"configuration file {path} is not a regular file")
    try:
        if path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"configuration file {path} is larger than "
                              f"{MAX_CONFIG_BYTES >> 20} MB; it is not a woolview configuration")
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"configuration file not found: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"configuration file {path} is not valid JSON: {exc}") from None
    except RecursionError:
        raise ConfigError(f"configuration file {path} is nested too deeply") from None
    except OSError as exc:
        raise ConfigError(f"cannot read configuration file {path}: "
                          f"{exc.strerror or exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"configuration file {path} must hold a JSON object")
    named = data.get("preset")
    if named is not None and preset_name is not None and named != preset_name:
        raise ConfigError(f"configuration file {path} is for preset {named!r}, not "
                          f"{preset_name!r}")
    name = named if named is not None else (preset_name or "sparse")
    if not isinstance(name, str) or name not in PRESETS:
        return _validate(data)
    return _validate(_merged(preset(name).model_dump(), data))


def _merged(base: dict, update: dict) -> dict:
    """``base`` with ``update``'s values, section by section (a copy)."""
    out = dict(base)
    for key, value in update.items():
        if key in _SECTIONS and isinstance(value, dict):
            out[key] = {**base[key], **value}
        else:
            out[key] = value
    return out
