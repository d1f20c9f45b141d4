"""The state of one review session, as plain Python (the Qt adapter is :mod:`.model`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import RegistrationConfig, preset
from ..core.tables import MarkerTable, MatchTable
from ..core.types import ImagePair
from ..deform.support import disagreement_cells
from ..fitting import RegistrationResult
from ..io.dataset import DatasetPair
from ..project import Project
from .state import new_session_id


@dataclass
class Session:
    """One pair under review: inputs, correspondences, markers and the latest result.

    ``result`` is the latest full-resolution registration (after a run, a
    re-fit or the last re-solve after an edit); ``residual`` holds, for every
    row of ``matches``, how far the deformation maps its before point from its
    after point (px).
    """

    pair: ImagePair
    config: RegistrationConfig = field(default_factory=lambda: preset("sparse"))
    matches: MatchTable = field(default_factory=MatchTable)
    markers: MarkerTable | None = None
    marker_images: dict[str, Path] | None = None
    result: RegistrationResult | None = None
    residual: np.ndarray | None = None
    project_path: Path | None = None
    summary: dict[str, Any] | None = None
    session_id: str = field(default_factory=new_session_id)
    resized: str | None = None
    """Which photo was resized to the other's size when the pair opened ("before", "after")."""
    resize_factor: float = 1.0
    """How much that photo was scaled (2.0: doubled)."""
    saved_disagreement: np.ndarray | None = None
    """The flow disagreement a reopened project was saved with (see :attr:`disagreement`)."""

    @property
    def disagreement(self) -> np.ndarray | None:
        """The photometric refinement's flow disagreement the session's correspondences
        are fitted with: the latest result's, else the reopened project's. A re-fit
        passes it on, so that the spline blend is placed as the run placed it."""
        if self.result is not None:
            return self.result.disagreement
        return self.saved_disagreement

    @property
    def marker_scale(self) -> tuple[float, float]:
        """Factors for marker positions found in the before / after marker photos
        (taken at the photos' own sizes) to the session's frame."""
        return (self.resize_factor if self.resized == "before" else 1.0,
                self.resize_factor if self.resized == "after" else 1.0)

    @property
    def name(self) -> str:
        if self.project_path is not None:
            return self.project_path.stem
        return self.pair.name

    @property
    def shape(self) -> tuple[int, int]:
        return self.pair.shape

    @property
    def dataset_pair(self) -> DatasetPair:
        """The pair's photos and marker photos, as the marker-truth loader reads them."""
        images = self.marker_images or {}
        return DatasetPair(
            fleece="", step="", before=self.pair.before_path, after=self.pair.after_path,
            before_markers=images.get("before_markers"), after_markers=images.get("after_markers"),
            name_override=self.pair.name,
        )

    def report(self) -> dict[str, Any] | None:
        """The summary of the latest result (``RegistrationResult.summary``), or the saved one.

        A re-fit of a reopened project detects no features: its feature counts
        are those of the run that made the correspondences, as the project saved them.
        """
        if self.result is None:
            return self.summary
        out = self.result.summary()
        saved = (self.summary or {}).get("counts")
        if self.result.features_before is None and isinstance(saved, dict):
            counts = dict(out["counts"])
            for key in ("features_before", "features_after"):
                if type(saved.get(key)) is int:
                    counts[key] = saved[key]
            out["counts"] = counts
        return out

    def to_project(self, ui: dict[str, Any] | None = None) -> Project:
        if self.pair.before_path is None or self.pair.after_path is None:
            raise ValueError("a session of in-memory images cannot be saved as a project")
        summary = self.report()
        if summary is not None:
            summary = {k: v for k, v in summary.items() if k != "config"}
        disagreement = self.disagreement
        if disagreement is not None:
            disagreement = disagreement_cells(disagreement, self.shape)
        return Project(
            before=self.pair.before_path, after=self.pair.after_path, name=self.pair.name,
            config=self.config, matches=self.matches.copy(),
            markers=None if self.markers is None else self.markers.copy(),
            marker_images=self.marker_images, summary=summary,
            ui={**(ui or {}), **({"resize": self.resized} if self.resized else {})},
            flow_disagreement=disagreement,
        )
