"""The dense-match classifier as a torch module, for training only.

Inference runs on :class:`woolview.dense.model.MLPWeights` in numpy; this module
turns a trained :class:`DenseMLP` into those arrays (:func:`weights_of`) and
back (:func:`module_of`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.errors import ConfigError
from ..dense.model import MLPWeights

try:
    import torch
    from torch import nn
except ImportError as exc:  # torch is the "train" extra
    raise ConfigError(
        "training needs PyTorch: pip install \"woolview[train]\" (for the CPU build: "
        "pip install torch --index-url https://download.pytorch.org/whl/cpu)"
    ) from exc

__all__ = ["DenseMLP", "module_of", "weights_of"]


class DenseMLP(nn.Module):
    """``n_inputs -> hidden... -> 2`` with ReLU; input standardisation built in.

    Parameters
    ----------
    n_inputs : int
        ``k + 1``.
    hidden : sequence of int
        Widths of the hidden layers.
    """

    def __init__(self, n_inputs: int, hidden: tuple[int, ...] = (64, 64)) -> None:
        super().__init__()
        self.n_inputs = int(n_inputs)
        self.hidden = tuple(int(h) for h in hidden)
        self.register_buffer("mean", torch.zeros(self.n_inputs))
        self.register_buffer("std", torch.ones(self.n_inputs))
        layers: list[nn.Module] = []
        width = self.n_inputs
        for h in self.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 2))
        self.net = nn.Sequential(*layers)

    def set_normalisation(self, x: np.ndarray) -> None:
        """Store the mean and deviation of training inputs ``x`` (N, n_inputs)."""
        x = np.asarray(x, np.float64)
        self.mean.copy_(torch.as_tensor(x.mean(0), dtype=torch.float32))
        self.std.copy_(torch.as_tensor(np.maximum(x.std(0), 1e-6), dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Class logits ``(N, 2)``: column 0 outlier, column 1 inlier."""
        return self.net((x - self.mean) / self.std)

    @torch.no_grad()
    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """Inlier probability of each row of ``x``."""
        t = torch.as_tensor(np.asarray(x, np.float32))
        return torch.softmax(self(t), dim=1)[:, 1].numpy().astype(np.float64)


def weights_of(model: DenseMLP, meta: dict[str, Any] | None = None) -> MLPWeights:
    """The numpy form of ``model`` (what a model file stores); ``meta`` gains
    ``n_inputs`` and ``hidden``."""
    lin = [m for m in model.net if isinstance(m, nn.Linear)]
    layers = [(m.weight.detach().numpy().astype(np.float32).copy(),
               m.bias.detach().numpy().astype(np.float32).copy()) for m in lin]
    info = dict(meta or {})
    info.update(n_inputs=model.n_inputs, hidden=list(model.hidden))
    return MLPWeights(layers, model.mean.numpy().astype(np.float32).copy(),
                      model.std.numpy().astype(np.float32).copy(), info)


def module_of(weights: MLPWeights) -> DenseMLP:
    """A :class:`DenseMLP` holding ``weights`` (to fine-tune a trained model)."""
    hidden = tuple(int(w.shape[0]) for w, _ in weights.layers[:-1])
    model = DenseMLP(weights.n_inputs, hidden)
    lin = [m for m in model.net if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for m, (w, b) in zip(lin, weights.layers):
            m.weight.copy_(torch.from_numpy(np.asarray(w, np.float32)))
            m.bias.copy_(torch.from_numpy(np.asarray(b, np.float32)))
        model.mean.copy_(torch.from_numpy(np.asarray(weights.mean, np.float32)))
        model.std.copy_(torch.from_numpy(np.asarray(weights.std, np.float32)))
    model.eval()
    return model
