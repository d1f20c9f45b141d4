"""Parameters of the sparse-to-dense stage."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

import woolview

__all__ = ["DEFAULT_MODEL_PATH", "DenseConfig"]

DEFAULT_MODEL_PATH = Path(woolview.__file__).resolve().parents[1] / "resources" / "dense_mlp.pt"
"""The classifier shipped with the repository (trained on the shared fleece dataset)."""


class DenseConfig(BaseModel):
    """Sparse-to-dense growth (thesis sections 4.3-4.5).

    Lengths are in pixels of the images given to :func:`woolview.dense.densify`
    (the defaults suit the rig's full 2464 x 1028 resolution).
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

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
    k: int = Field(5, ge=2, le=32, description="inlier neighbours of the geometric input (eq. 4.3)")
    threshold: float = Field(0.75, gt=0.0, lt=1.0, description="MLP inlier probability to accept")
    batch_size: int = Field(300, ge=1, description="grid points classified per growth step")
    refit_every: int = Field(
        400, ge=0, description="with predict='deformation': re-fit the deformation after this "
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
        20000, ge=1, description="grid points at most (the grid is thinned above it)"
    )
    min_edge_distance: float = Field(
        0.0, ge=0.0, description="drop candidates closer than this to the after-fleece border"
    )
    post_filter_tau: float = Field(
        0.5, ge=0.0, description="ARAP rigidity filter (eq. 3.2) over sparse + added matches "
        "after the growth; added matches it prunes are dropped (0: off)"
    )
    post_filter_k: int = Field(8, ge=2, le=64, description="graph neighbours of that filter")
    filter_every: int = Field(
        0, ge=0, description="also run that filter during the growth after this many accepted "
        "matches, so that pruned ones stop serving as neighbours (0: only at the end)"
    )
    seed_rounds: int = Field(
        1, ge=0, le=8, description="rounds of wide-search seeding for the points the growth "
        "left (flaps that slid or tore loose), each followed by more growth (0: off)"
    )
    seed_spacing: float = Field(20.0, gt=0.0, description="at most one seed point per cell of this size")
    seed_radius: int = Field(160, ge=1, le=512, description="half-width of the seed search window")
    seed_step: int = Field(8, ge=1, le=32, description="spacing of the seed window positions")
    seed_bin_size: int | None = Field(
        None, ge=2, le=64, description="SIFT cell width of the seed search's descriptors "
        "(None: bin_size, whose descriptors are then reused)"
    )
    seed_ratio: float = Field(
        0.9, gt=0.0, le=1.0, description="seed ratio test: best over second-best distance"
    )
    seed_threshold: float = Field(
        0.5, ge=0.0, lt=1.0, description="MLP probability a seed needs against its fellow seeds"
    )
    arap_iterations: int = Field(60, ge=1, le=1000, description="local-global iterations per re-fit")
    arap_tol: float = Field(0.05, gt=0.0, description="ARAP re-fit stop: largest vertex step")
    model_path: Path | None = Field(
        None, description="trained classifier (.pt); None: the shipped resources/dense_mlp.pt "
        "(kept out of saved configurations, which stay portable)"
    )

    @property
    def resolved_model_path(self) -> Path:
        """``model_path``, or the shipped model when it is None."""
        return DEFAULT_MODEL_PATH if self.model_path is None else Path(self.model_path)
