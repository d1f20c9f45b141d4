"""Named registration methods for evaluation: presets, variants, identity and peers.

A method spec is a preset name (``rigid``, ``sparse``), a preset with dotted
overrides (``sparse:deform.method=ed,filter.tau=0.3``), ``identity`` or the name of
a peer in :data:`woolview.eval.peers.PEERS` (``dis``, ``farneback``, ``tvl1``,
``lk``, ``gms``), optionally with ``:param=value`` overrides too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import PRESETS, RegistrationConfig, preset
from ..core.errors import ConfigError
from ..core.progress import CancelArg
from ..core.types import ImagePair, Matches
from ..fitting import fleece_masks
from ..skirting import removed_mask

IDENTITY = "identity"


@dataclass
class MethodOutput:
    """What one method produced on one pair, in the before frame."""

    method: str
    map_x: np.ndarray
    map_y: np.ndarray
    before_mask: np.ndarray
    after_mask: np.ndarray
    removed: np.ndarray
    seconds: float
    matches: Matches | None = None
    putative: int | None = None
    timings: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    confidence: np.ndarray | None = None
    """The registration's per-pixel confidence (presets only)."""


def _parse_value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"sparse:deform.method=ed,filter.tau=0.3"`` -> ``("sparse", {...})``."""
    name, _, rest = spec.strip().partition(":")
    overrides: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise ConfigError(f"method {spec!r}: override {item!r} needs key=value")
        overrides[key.strip()] = _parse_value(value.strip())
    return name, overrides


def known_methods() -> list[str]:
    from .peers import PEERS

    return list(dict.fromkeys([IDENTITY, *PRESETS, *PEERS]))


def method_config(spec: str) -> RegistrationConfig | None:
    """The pipeline configuration of a preset-based spec (None for identity and peers)."""
    name, overrides = parse_spec(spec)
    if name not in PRESETS:
        return None
    return preset(name).with_overrides(overrides)


def validate_spec(spec: str) -> None:
    """Raise :class:`ConfigError` for an unknown method or a bad override."""
    name, _ = parse_spec(spec)
    if name not in known_methods():
        raise ConfigError(
            f"unknown method {name!r}; choose from {', '.join(known_methods())} "
            "(presets take overrides, e.g. sparse:deform.method=ed)"
        )
    method_config(spec)


class MaskCache:
    """Fleece masks of a pair, segmented once and shared by every method."""

    def __init__(self, pair: ImagePair, config: RegistrationConfig | None = None) -> None:
        self.pair = pair
        self.config = config or preset("sparse")
        self._masks: tuple[np.ndarray, np.ndarray] | None = None
        self.seconds = 0.0

    def get(self) -> tuple[np.ndarray, np.ndarray]:
        if self._masks is None:
            t = time.perf_counter()
            self._masks = fleece_masks(self.pair, self.config.segment)
            self.seconds = time.perf_counter() - t
        return self._masks


def run_method(
    spec: str,
    pair: ImagePair,
    masks: MaskCache | None = None,
    cancel: CancelArg = None,
    *,
    dense_model: str | Path | None = None,
) -> MethodOutput:
    """Run one method on a pair.

    Presets run the full pipeline (their own segmentation included in the
    seconds); identity and peers use the shared masks, and their seconds include
    the segmentation once so that all methods are timed load-to-map alike.
    ``dense_model`` replaces the dense classifier of presets that densify (the
    held-out model of the pair's fleece).
    """
    from ..pipeline import register
    from .peers import run_peer

    validate_spec(spec)
    name, overrides = parse_spec(spec)
    masks = masks or MaskCache(pair)
    cfg = method_config(spec)
    if cfg is not None and cfg.densify and dense_model is not None:
        cfg = cfg.with_overrides({"dense.model_path": str(dense_model)})
    if cfg is not None:
        t = time.perf_counter()
        r = register(pair, cfg, cancel=cancel)
        return MethodOutput(
            method=spec, map_x=r.map_x, map_y=r.map_y, before_mask=r.before_mask,
            after_mask=r.after_mask, removed=r.removed, seconds=time.perf_counter() - t,
            matches=r.matches, putative=len(r.putative), timings=dict(r.timings),
            confidence=r.confidence,
        )
    before_mask, after_mask = masks.get()
    sk = masks.config.skirting
    t = time.perf_counter()
    if name == IDENTITY:
        h, w = pair.shape
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        map_x = np.where(before_mask, xx, np.nan).astype(np.float32)
        map_y = np.where(before_mask, yy, np.nan).astype(np.float32)
        matches, info = None, {}
    else:
        out = run_peer(name, pair.before, pair.after, before_mask, after_mask, cancel=cancel,
                       **overrides)
        map_x, map_y, matches, info = out.map_x, out.map_y, out.matches, out.info
    t_map = time.perf_counter() - t
    removed = removed_mask(before_mask, after_mask, map_x, map_y, min_area=sk.min_area,
                           smooth_radius=sk.smooth_radius, beyond_frame=sk.beyond_frame)
    seconds = time.perf_counter() - t + masks.seconds
    return MethodOutput(
        method=spec, map_x=map_x, map_y=map_y, before_mask=before_mask, after_mask=after_mask,
        removed=removed, seconds=seconds, matches=matches,
        timings={"segment": masks.seconds, "map": t_map}, info=info,
    )
