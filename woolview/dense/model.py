"""The inlier/outlier classifier of the dense correspondences (thesis section 4.4).

A small MLP, ``k + 1 -> 64 -> 64 -> 2`` with ReLU, on the input of
:func:`woolview.dense.features.input_vector`, its inputs standardised by stored
means and deviations. Inference is plain numpy: a model file is a ``.npz``
(``format``, ``meta`` as JSON text, ``mean``, ``std``, ``w0, b0, w1, b1, ...``)
read with ``allow_pickle=False``, so running the dense stage needs no torch and
loads no code from the file. Training (:mod:`woolview.training`) writes it.

The classifier shipped with woolview lives inside the installed package
(``woolview.resources``) and is found with :mod:`importlib.resources`.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..core.atomic import atomic_write_bytes
from ..core.errors import ConfigError

__all__ = ["FORMAT", "MLPWeights", "held_out_model_path", "load_weights", "save_weights",
           "shipped_weights_path"]

FORMAT = "woolview-dense-mlp/2"
SHIPPED = "dense_mlp.npz"
"""File name of the shipped classifier in the ``woolview.resources`` package."""


@dataclass
class MLPWeights:
    """A trained classifier as plain arrays, for fast batched inference in numpy.

    Attributes
    ----------
    layers : list of (W, b)
        ``W`` is ``(out, in)`` float32, as in :class:`torch.nn.Linear`.
    mean, std : (n_inputs,) float32
    meta : dict
        What the inputs mean (``k``, ``bin_size``, ``residual_scale``, ``trim``)
        and how the model was trained.
    """

    layers: list[tuple[np.ndarray, np.ndarray]]
    mean: np.ndarray
    std: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_inputs(self) -> int:
        return len(self.mean)

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """Inlier probability of each row of ``x`` (N, n_inputs)."""
        h = (np.asarray(x, np.float32).reshape(-1, self.n_inputs) - self.mean) / self.std
        for i, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if i < len(self.layers) - 1:
                np.maximum(h, 0.0, out=h)
        z = h[:, 1] - h[:, 0]
        return 1.0 / (1.0 + np.exp(-np.clip(z.astype(np.float64), -60, 60)))


def save_weights(path: str | Path, weights: MLPWeights) -> Path:
    """Write ``weights`` to ``path`` (``.npz``) atomically."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "meta": np.array(json.dumps(weights.meta, sort_keys=True)),
        "mean": np.asarray(weights.mean, np.float32),
        "std": np.asarray(weights.std, np.float32),
    }
    for i, (w, b) in enumerate(weights.layers):
        arrays[f"w{i}"] = np.asarray(w, np.float32)
        arrays[f"b{i}"] = np.asarray(b, np.float32)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _read(path: Path) -> MLPWeights:
    try:
        with np.load(path, allow_pickle=False) as data:
            files = set(data.files)
            if "format" not in files or str(data["format"]) != FORMAT:
                raise ConfigError(f"{path} is not a woolview dense model ({FORMAT})")
            meta = json.loads(str(data["meta"]))
            n = sum(1 for f in files if f.startswith("w") and f[1:].isdigit())
            layers = [(data[f"w{i}"].astype(np.float32), data[f"b{i}"].astype(np.float32))
                      for i in range(n)]
            mean = data["mean"].astype(np.float32)
            std = data["std"].astype(np.float32)
    except ConfigError:
        raise
    except Exception as exc:  # a corrupt or foreign file: zip, key or JSON errors
        raise ConfigError(f"cannot read dense model {path}: {exc}") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"dense model {path}: its metadata is not a JSON object")
    _check_shapes(path, layers, mean, std)
    _check_meta(path, meta, len(mean))
    return MLPWeights(layers, mean, std, meta)


def _check_meta(path: Path, meta: dict[str, Any], n_inputs: int) -> None:
    """The metadata must say what the inputs mean: ``k`` (required, ``n_inputs == k + 1``),
    and where present ``residual_scale`` (> 0), ``trim`` (>= 0), ``bin_size`` (>= 2)."""
    k = meta.get("k")
    if type(k) is not int:
        raise ConfigError(f"dense model {path}: its metadata does not say how many neighbours "
                          "(k) its inputs use; train it again with woolview train-dense")
    if k < 2 or n_inputs != k + 1:
        raise ConfigError(f"dense model {path}: its metadata says k={k}, but the model takes "
                          f"{n_inputs} inputs (k + 1 expected)")
    scale = meta.get("residual_scale", 1.0)
    if type(scale) not in (int, float) or not (np.isfinite(scale) and scale > 0):
        raise ConfigError(f"dense model {path}: residual_scale must be a positive number, "
                          f"got {scale!r}")
    for key, low in (("trim", 0), ("bin_size", 2)):
        value = meta.get(key, low)
        if type(value) is not int or value < low:
            raise ConfigError(f"dense model {path}: {key} must be a whole number >= {low}, "
                              f"got {value!r}")


def _check_shapes(path: Path, layers: list[tuple[np.ndarray, np.ndarray]], mean: np.ndarray,
                  std: np.ndarray) -> None:
    width = len(mean)
    if not layers or std.shape != mean.shape or mean.ndim != 1:
        raise ConfigError(f"dense model {path} is damaged (no layers or bad normalisation)")
    for w, b in layers:
        if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
            raise ConfigError(f"dense model {path} is damaged (layer shapes do not chain)")
        width = w.shape[0]
    if width != 2:
        raise ConfigError(f"dense model {path} does not end in two classes")
    if not all(np.isfinite(w).all() and np.isfinite(b).all() for w, b in layers) or not (
            np.isfinite(mean).all() and np.isfinite(std).all() and (std > 0).all()):
        raise ConfigError(f"dense model {path} holds non-finite weights")


@lru_cache(maxsize=4)
def _cached(path: str, mtime_ns: int, size: int) -> MLPWeights:
    return _read(Path(path))


def shipped_weights_path() -> Path:
    """Where the shipped classifier lies in the installed package."""
    ref = resources.files("woolview.resources").joinpath(SHIPPED)
    with resources.as_file(ref) as p:
        return Path(p)


def load_weights(path: str | Path | None = None) -> MLPWeights:
    """A classifier from a ``.npz`` model file (the shipped one when ``path`` is None).

    Cached per file, modification time and size.

    Raises
    ------
    ConfigError
        The file is missing, damaged or not a woolview dense model.
    """
    p = shipped_weights_path() if path is None else Path(path)
    if not p.is_file():
        where = "the shipped dense model" if path is None else "dense model"
        raise ConfigError(f"{where} not found: {p}")
    if p.suffix == ".pt":
        raise ConfigError(f"{p} is a torch file of an older woolview; dense models are now "
                          "plain .npz files: train it again with `woolview train-dense`")
    st = p.resolve().stat()
    return _cached(str(p.resolve()), st.st_mtime_ns, st.st_size)


def held_out_model_path(model_path: str | Path, group: str) -> Path:
    """The model trained without the fleece ``group`` beside ``model_path``:
    ``<stem>_without_<group>.npz`` (``woolview train-dense --leave-one-out``)."""
    model_path = Path(model_path)
    return model_path.with_name(f"{model_path.stem}_without_{group}.npz")
