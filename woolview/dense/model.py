"""The inlier/outlier classifier of the dense correspondences (thesis section 4.4).

A small MLP, ``k + 1 -> 64 -> 64 -> 2`` with ReLU, on the input of
:func:`woolview.dense.features.input_vector`, its inputs standardised by stored
means and deviations, or an ensemble of such MLPs trained alike from different
seeds, whose inlier probability is the mean of theirs. Inference is plain numpy:
a model file is a ``.npz`` read with ``allow_pickle=False``, so running the
dense stage needs no torch and loads no code from the file. Training
(:mod:`woolview.training`) writes it. One MLP is ``format``
``woolview-dense-mlp/2`` (``meta`` as JSON text, ``mean``, ``std``, ``w0, b0,
w1, b1, ...``); an ensemble is ``woolview-dense-mlp/3`` (``meta``, ``members``
and each member's arrays prefixed ``m0_``, ``m1_``, ...).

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

__all__ = ["FORMAT", "FORMAT_ENSEMBLE", "Classifier", "MLPEnsemble", "MLPWeights",
           "classifier_card", "classifier_info", "held_out_model_path", "load_weights", "save_weights",
           "shipped_weights_path"]

FORMAT = "woolview-dense-mlp/2"
FORMAT_ENSEMBLE = "woolview-dense-mlp/3"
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


@dataclass
class MLPEnsemble:
    """MLPs trained alike from different seeds; a candidate's inlier probability is
    the mean of theirs.

    One training of the classifier is a draw: two seeds of the same command give the
    same held-out AUC but disagree on a few candidates, and a few candidates decide
    where the growth goes. The mean of several draws disagrees less.

    Attributes
    ----------
    members : list of MLPWeights
        All take the same inputs. Their layers are stacked once, when the ensemble
        is made: make a new ensemble rather than change them.
    meta : dict
        As :attr:`MLPWeights.meta`, for the ensemble.
    """

    members: list[MLPWeights]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.members:
            raise ValueError("an ensemble needs at least one member")
        if len({m.n_inputs for m in self.members}) != 1:
            raise ValueError("the ensemble's members take different numbers of inputs")
        self._stacked = _stack(self.members)

    @property
    def n_inputs(self) -> int:
        return self.members[0].n_inputs

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """Mean inlier probability of the members for each row of ``x`` (N, n_inputs)."""
        if self._stacked is None:
            total = self.members[0].predict_proba(x)
            for m in self.members[1:]:
                total += m.predict_proba(x)
            return total / len(self.members)
        first, rest = self._stacked
        x = np.asarray(x, np.float32).reshape(-1, self.n_inputs)
        w0, b0 = first
        h = (x @ w0.T + b0).reshape(len(x), len(self.members), -1).transpose(1, 0, 2)
        for w, b in rest:
            np.maximum(h, 0.0, out=h)
            h = np.matmul(h, w.transpose(0, 2, 1)) + b[:, None, :]
        z = (h[..., 1] - h[..., 0]).astype(np.float64)
        return (1.0 / (1.0 + np.exp(-np.clip(z, -60, 60)))).mean(axis=0)


def _stack(members: list[MLPWeights]
           ) -> tuple[tuple[np.ndarray, np.ndarray], list[tuple[np.ndarray, np.ndarray]]] | None:
    """The members' layers stacked for one product per layer, each member's input
    standardisation folded into its first layer; None where their shapes differ."""
    shapes = {tuple(w.shape for w, _ in m.layers) for m in members}
    if len(shapes) != 1:
        return None
    w0 = np.concatenate([m.layers[0][0] / m.std for m in members]).astype(np.float32)
    b0 = np.concatenate([b - w @ (m.mean / m.std) for m in members
                         for w, b in [m.layers[0]]]).astype(np.float32)
    rest = [(np.stack([m.layers[i][0] for m in members]).astype(np.float32),
             np.stack([m.layers[i][1] for m in members]).astype(np.float32))
            for i in range(1, len(members[0].layers))]
    return (w0, b0), rest


Classifier = MLPWeights | MLPEnsemble
"""What a dense model file holds: one MLP or an ensemble of them."""


def _member_arrays(weights: MLPWeights, prefix: str) -> dict[str, np.ndarray]:
    arrays = {f"{prefix}mean": np.asarray(weights.mean, np.float32),
              f"{prefix}std": np.asarray(weights.std, np.float32)}
    for i, (w, b) in enumerate(weights.layers):
        arrays[f"{prefix}w{i}"] = np.asarray(w, np.float32)
        arrays[f"{prefix}b{i}"] = np.asarray(b, np.float32)
    return arrays


def save_weights(path: str | Path, weights: Classifier) -> Path:
    """Write ``weights`` (one MLP or an ensemble) to ``path`` (``.npz``) atomically."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps(weights.meta, sort_keys=True))}
    if isinstance(weights, MLPEnsemble):
        arrays["format"] = np.array(FORMAT_ENSEMBLE)
        arrays["members"] = np.array(len(weights.members))
        for j, m in enumerate(weights.members):
            arrays.update(_member_arrays(m, f"m{j}_"))
    else:
        arrays["format"] = np.array(FORMAT)
        arrays.update(_member_arrays(weights, ""))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _read_member(path: Path, data: Any, files: set[str], prefix: str) -> MLPWeights:
    n = sum(1 for f in files if f.startswith(prefix + "w") and f[len(prefix) + 1:].isdigit())
    layers = [(data[f"{prefix}w{i}"].astype(np.float32), data[f"{prefix}b{i}"].astype(np.float32))
              for i in range(n)]
    mean = data[f"{prefix}mean"].astype(np.float32)
    std = data[f"{prefix}std"].astype(np.float32)
    _check_shapes(path, layers, mean, std)
    return MLPWeights(layers, mean, std)


def _read(path: Path) -> Classifier:
    try:
        with open(path, "rb") as f:
            is_zip = f.read(4) == b"PK\x03\x04"
    except OSError as exc:
        raise ConfigError(f"cannot read dense model {path}: {exc}") from None
    if not is_zip:  # np.load would take it for a pickle and say how to load it unsafely
        raise ConfigError(f"cannot read dense model {path}: it is not an .npz archive")
    try:
        with np.load(path, allow_pickle=False) as data:
            files = set(data.files)
            fmt = str(data["format"]) if "format" in files else None
            if fmt not in (FORMAT, FORMAT_ENSEMBLE):
                raise ConfigError(f"{path} is not a woolview dense model ({FORMAT} or "
                                  f"{FORMAT_ENSEMBLE})")
            meta = json.loads(str(data["meta"]))
            if fmt == FORMAT:
                members = [_read_member(path, data, files, "")]
            else:
                count = int(data["members"])
                if count < 1:
                    raise ConfigError(f"dense model {path} is damaged (an ensemble of "
                                      f"{count} members)")
                members = [_read_member(path, data, files, f"m{j}_") for j in range(count)]
    except ConfigError:
        raise
    except Exception as exc:  # a corrupt or foreign file: zip, key or JSON errors
        raise ConfigError(f"cannot read dense model {path}: {exc}") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"dense model {path}: its metadata is not a JSON object")
    if len({m.n_inputs for m in members}) != 1:
        raise ConfigError(f"dense model {path} is damaged (its members take different inputs)")
    _check_meta(path, meta, members[0].n_inputs)
    if fmt == FORMAT:
        members[0].meta = meta
        return members[0]
    return MLPEnsemble(members, meta)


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
def _cached(path: str, mtime_ns: int, size: int) -> Classifier:
    return _read(Path(path))


def shipped_weights_path() -> Path:
    """Where the shipped classifier lies in the installed package."""
    ref = resources.files("woolview.resources").joinpath(SHIPPED)
    with resources.as_file(ref) as p:
        return Path(p)


def load_weights(path: str | Path | None = None) -> Classifier:
    """A classifier (one MLP or an ensemble) from a ``.npz`` model file (the shipped one
    when ``path`` is None).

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


def classifier_card(path: str | Path | None = None) -> dict[str, Any]:
    """What a model file is, for a report: ``model`` (the file's name, ``"shipped"`` for
    the shipped one), ``members`` (MLPs averaged), ``trained_on`` (fleeces, where its
    metadata says), ``heldout_auc`` and ``heldout_fleeces`` (the AUC of its training's
    validation run, on those fleeces).

    Raises
    ------
    ConfigError
        As :func:`load_weights`.
    """
    return {"model": "shipped" if path is None else Path(path).name,
            **classifier_info(load_weights(path))}


def classifier_info(weights: Classifier) -> dict[str, Any]:
    """:func:`classifier_card` of a classifier in memory, without its file's name."""
    members = len(weights.members) if isinstance(weights, MLPEnsemble) else 1
    trained = weights.meta.get("trained_on")
    auc = weights.meta.get("heldout_auc")
    held = weights.meta.get("heldout_fleeces")
    return {"members": members,
            "trained_on": sorted(str(f) for f in trained) if isinstance(trained, list) else None,
            "heldout_auc": float(auc) if isinstance(auc, (int, float)) else None,
            "heldout_fleeces": [str(f) for f in held] if isinstance(held, list) else None}
