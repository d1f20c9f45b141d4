"""Which wool of the before image was removed."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from scipy import ndimage


def warp_to_before(after: np.ndarray, map_x: np.ndarray, map_y: np.ndarray,
                   fill: int = 0) -> np.ndarray:
    """The after photo drawn in the before frame (``cv2.remap`` per the map contract).

    Pixels with a NaN map (outside the before fleece) get ``fill``.
    """
    mx, my = _remap_coordinates(map_x), _remap_coordinates(map_y)
    return cv2.remap(after, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=(fill, fill, fill) if after.ndim == 3 else fill)


def _remap_coordinates(m: np.ndarray) -> np.ndarray:
    """A float32 copy of a map for ``cv2.remap``, NaN made -1e6 (outside any photo)."""
    out = np.array(m, dtype=np.float32)
    cv2.patchNaNs(out, -1e6)
    return out


def removed_mask(
    before_mask: np.ndarray,
    after_mask: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    *,
    min_area: int = 200,
    smooth_radius: int = 3,
    beyond_frame: Literal["edge", "kept"] = "edge",
) -> np.ndarray:
    """Wool inside the before fleece whose mapped position lies outside the after fleece.

    Wool the map puts beyond the after photo's frame has left the view. Kept wool stays
    joined to the fleece, so where it left, the after fleece reaches that edge of the
    frame; where the after photo shows background at that edge, nothing left the view
    there and the wool is removed (``beyond_frame="edge"``: the after mask is read at
    the frame's nearest pixel). ``"kept"`` keeps all wool mapped beyond the frame.

    Parameters
    ----------
    before_mask, after_mask : (H, W) bool
    map_x, map_y : (H, W) float
        The before->after map (NaN outside the before fleece).
    min_area : int
        Removed regions smaller than this many pixels are dropped as noise.
    smooth_radius : int
        Radius of a morphological opening that removes one-pixel slivers.
    beyond_frame : {"edge", "kept"}
        Wool mapped beyond the after photo's frame: judged at the frame's edge, or kept.

    Returns
    -------
    (H, W) bool
    """
    before_mask = np.asarray(before_mask, dtype=bool)
    if beyond_frame not in ("edge", "kept"):
        raise ValueError(f"beyond_frame must be 'edge' or 'kept', got {beyond_frame!r}")
    mx, my = _remap_coordinates(map_x), _remap_coordinates(map_y)
    border = cv2.BORDER_REPLICATE if beyond_frame == "edge" else cv2.BORDER_CONSTANT
    kept_f = cv2.remap(np.asarray(after_mask, dtype=np.uint8) * 255, mx, my, cv2.INTER_LINEAR,
                       borderMode=border, borderValue=255)
    kept_f[(mx < -1e5) | (my < -1e5)] = 255  # no map here (NaN): never removed
    removed = before_mask & (kept_f < 128)
    if smooth_radius > 0:
        k = cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * smooth_radius + 1, 2 * smooth_radius + 1)
        )
        removed = cv2.morphologyEx(removed.view(np.uint8), cv2.MORPH_OPEN, k).view(bool)
    if min_area > 0 and removed.any():
        labels, n = ndimage.label(removed)
        sizes = np.bincount(labels.ravel())
        small = sizes < min_area
        small[0] = True
        removed = ~small[labels]
    return removed & before_mask
