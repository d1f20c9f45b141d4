"""Re-solving the deformation after an edit, and the pictures the views show.

Plain Python on top of the library (no Qt): :class:`SolveEngine` keeps the
current deformation of a session and answers :class:`SolveRequest` s, which the
app's solve worker sends it one at a time. Each solve is the library's own
:func:`woolview.fitting.fit_and_map` warm-started from the current deformation
(with the pipeline's second, stretching fit near the tear, and its spline where the
fit is unsure, placed with the run's photometric disagreement, both left out of
previews): moving a handle's after end re-solves the factorised ARAP system, any
other edit rebuilds it on the same mesh (``ARAPDeformation.refit``); other
models are fitted anew.

A *preview* request (sent while a handle is being dragged) stops the solve
early and maps the wool coarsely (at the
engine's :attr:`~SolveEngine.preview_scale`, coarser than the display's), with
no residuals; the final request, sent when the drag ends, solves to the
configured tolerance at full resolution and yields a new
:class:`~woolview.fitting.RegistrationResult`. A final request after an edit
that was not a drag can ask for a preview first (``staged``), so the user sees
the edit's effect before the full solve is done.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.config import RegistrationConfig
from ..core.progress import CancelArg, check_cancel
from ..core.types import ImagePair, Matches
from ..deform import ARAPDeformation, Deformation, model_of
from ..fitting import RegistrationResult, fit_and_map
from ..skirting import warp_to_before

PREVIEW_MAX_SIDE = 1400
"""The display maps are computed at 1/k resolution, the smallest k bringing the
long side of the image under this (k divides the mesh spacing)."""

PREVIEW_DRAG_MAX_SIDE = 700
"""Previews while dragging are mapped at 1/k resolution, the smallest k bringing the
long side under this (k divides the mesh spacing): 1/4 for a 2464 px photo."""

PREVIEW_ITERATIONS = 1
PREVIEW_TOL = 0.1
"""A drag previews after at most this many warm-started iterations (each move
starts from the previous one, and the release solves to the configured tolerance).
On fleece00 one iteration after a 23 px move of a handle leaves the map within
0.22 px of the converged one: less than a pixel of the 1/4 preview."""


@dataclass
class SolveRequest:
    """Handles to solve for, and every match (for residuals)."""

    generation: int
    handles_before: np.ndarray
    handles_after: np.ndarray
    all_before: np.ndarray
    all_after: np.ndarray
    preview: bool = False
    handles_origin: np.ndarray | None = None
    handles_weight: np.ndarray | None = None
    staged: bool = False
    """A final request whose worker shows a preview first (an edit that was no drag)."""

    @property
    def handles(self) -> Matches:
        """The handles as the library's correspondences."""
        return Matches(self.handles_before, self.handles_after,
                       origin=self.handles_origin if self.handles_origin is not None else "manual",
                       weight=self.handles_weight)


@dataclass
class SolveOutput:
    """What the views need after a solve; ``result`` only for full solves."""

    generation: int
    preview: bool
    scale: int
    deformation: Deformation
    warped: np.ndarray
    removed: np.ndarray
    lines: list[np.ndarray]
    residual: np.ndarray
    """One per row of the request's matches; empty for a preview."""
    result: RegistrationResult | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    rebuilt: bool = False
    iterations: int = 0
    engine_id: int = 0
    finished_at: float = 0.0
    """``time.perf_counter()`` when the worker finished it (for latency figures)."""

    @property
    def total_seconds(self) -> float:
        return float(sum(self.seconds.values()))


def display_scale(shape: tuple[int, int], spacing: int | None,
                  max_side: int = PREVIEW_MAX_SIDE) -> int:
    """The display downsampling factor for an image of ``shape``."""
    long_side = max(shape)
    for k in range(1, 65):
        if (spacing is None or spacing % k == 0) and long_side / k <= max_side:
            return k
    return 1


class SolveEngine:
    """The current deformation of one session, updated by :meth:`solve`."""

    _next_id = 0

    def __init__(self, pair: ImagePair, result: RegistrationResult,
                 config: RegistrationConfig | None = None,
                 max_side: int = PREVIEW_MAX_SIDE,
                 preview_max_side: int = PREVIEW_DRAG_MAX_SIDE) -> None:
        SolveEngine._next_id += 1
        self.engine_id = SolveEngine._next_id
        self.pair = pair
        self.result = result
        self.config = config or result.config
        self.deformation = result.deformation
        mesh = getattr(model_of(self.deformation), "mesh", None)
        spacing = getattr(mesh, "spacing", None)
        self.scale = display_scale(pair.shape, spacing, max_side)
        """Downsampling of the pictures of a full solve (the display's)."""
        self.preview_scale = max(self.scale, display_scale(pair.shape, spacing, preview_max_side))
        """Downsampling of a preview's map, removed wool and warped photo."""
        self.preview_iterations = PREVIEW_ITERATIONS

    @property
    def is_arap(self) -> bool:
        model = model_of(self.deformation)
        return isinstance(model, ARAPDeformation) and model.solver is not None

    def output_from_result(self, result: RegistrationResult, generation: int = 0,
                           residual: np.ndarray | None = None) -> SolveOutput:
        """Display pictures of an existing full result (no solve)."""
        k = self.scale
        t = time.perf_counter()
        mx = np.ascontiguousarray(result.map_x[::k, ::k])
        my = np.ascontiguousarray(result.map_y[::k, ::k])
        warped = warp_to_before(self.pair.after, mx, my)
        removed = np.ascontiguousarray(result.removed[::k, ::k])
        if residual is None:
            m = result.matches
            residual = self.residual(result.deformation, m.before_xy, m.after_xy)
        return SolveOutput(generation, False, k, result.deformation, warped, removed,
                           list(result.skirting_line), residual, result,
                           {"display": time.perf_counter() - t}, engine_id=self.engine_id)

    @staticmethod
    def residual(deformation: Deformation, before_xy: np.ndarray,
                 after_xy: np.ndarray) -> np.ndarray:
        if len(before_xy) == 0:
            return np.zeros(0)
        return np.linalg.norm(deformation.transform(before_xy) - after_xy, axis=1)

    def solve(self, req: SolveRequest, cancel: CancelArg = None) -> SolveOutput:
        """Solve for ``req`` and make the pictures; the engine keeps the new deformation.

        Raises
        ------
        TooFewMatchesError
            Fewer handles than the model needs.
        Cancelled
            ``cancel`` said so (checked between steps).
        """
        seconds: dict[str, float] = {}
        dc = self.config.deform
        full = self.result
        handles = req.handles
        t = time.perf_counter()
        previous = self.deformation
        deformation, wool = fit_and_map(
            handles, full.before_mask, full.after_mask, self.config, warm_start=previous,
            iterations=self.preview_iterations if req.preview else dc.iterations,
            tol=PREVIEW_TOL if req.preview else dc.tol,
            scale=self.preview_scale if req.preview else 1, stretch=not req.preview,
            disagreement=full.disagreement, timings=seconds, cancel=cancel)
        seconds["solve"] = seconds.pop("deform", time.perf_counter() - t)
        fitted, before = model_of(deformation), model_of(previous)
        reused = (isinstance(fitted, ARAPDeformation) and isinstance(before, ARAPDeformation)
                  and fitted.solver is not None and fitted.solver.shares_system(before.solver))
        n_iter = getattr(fitted, "iterations", 0)
        self.deformation = deformation
        check_cancel(cancel)
        if req.preview:
            k = self.preview_scale
            t = time.perf_counter()
            warped = warp_to_before(self.pair.after, wool.map_x, wool.map_y)
            seconds["warp"] = time.perf_counter() - t
            return SolveOutput(req.generation, True, k, deformation, warped, wool.removed,
                               wool.skirting_line, np.zeros(0), None, seconds, not reused,
                               n_iter, self.engine_id, time.perf_counter())
        k = self.scale
        t = time.perf_counter()
        warped = warp_to_before(self.pair.after, np.ascontiguousarray(wool.map_x[::k, ::k]),
                                np.ascontiguousarray(wool.map_y[::k, ::k]))
        removed = np.ascontiguousarray(wool.removed[::k, ::k])
        seconds["warp"] = time.perf_counter() - t
        # the run's confidence map (and its summary) belong to the run's map, not this one
        result = dataclasses.replace(
            full, correspondences=handles, deformation=deformation, map_x=wool.map_x,
            map_y=wool.map_y, removed=wool.removed, skirting_line=wool.skirting_line,
            confidence=None, stages={k: v for k, v in full.stages.items() if k != "confidence"},
        )
        t = time.perf_counter()
        residual = self.residual(deformation, req.all_before, req.all_after)
        seconds["residual"] = time.perf_counter() - t
        return SolveOutput(req.generation, False, k, deformation, warped, removed,
                           wool.skirting_line, residual, result, seconds, not reused, n_iter,
                           self.engine_id, time.perf_counter())
