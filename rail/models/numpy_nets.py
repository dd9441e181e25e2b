"""Inference copies of the networks in numpy float32: far cheaper than torch per call on small batches.
The single-observation policy path is a compiled kernel (≈14 µs for the 5×256 policy in the run loop, against
≈50 µs through numpy and 115–165 µs in torch)."""

from __future__ import annotations

import numpy as np

from rail.errors import RailError
from rail.models import kernels
from rail.models.mlp import numpy_forward
from rail.models.nets import Discriminator, GaussianPolicy


class NumpyPolicy:
    """μ(s) of every stacked model; `act` is the single-model, single-observation path."""

    def __init__(self, policy: GaussianPolicy) -> None:
        self.layers = policy.net.numpy_layers()
        self.mean = policy.z.mean.numpy()
        self.std = policy.z.std.numpy()
        self.act_dim, self.members = policy.act_dim, policy.members
        self.log_std_min, self.log_std_max = policy.log_std_min, policy.log_std_max
        folded = _fold_zscore(self.layers, self.mean, self.std)
        self.row_weights = tuple(np.ascontiguousarray(w, np.float32) for w, _ in folded)
        self.row_biases = tuple(np.ascontiguousarray(b, np.float32) for _, b in folded)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """obs (N seeds, B, obs_dim) -> action means (N, B, act_dim); an ensemble's: its members' mean."""
        z = ((obs - self.mean) / self.std).astype(np.float32)
        if self.members == 1:
            return numpy_forward(self.layers, z)[..., : self.act_dim]
        mu = numpy_forward(self.layers, np.repeat(z, self.members, axis=0))[..., : self.act_dim]
        return mu.reshape(len(z), self.members, *mu.shape[1:]).mean(1)

    def act(self, obs: np.ndarray, noise: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """μ(s) + σ(s)·noise of model 0 for one observation (obs_dim,), clipped to [low, high]: one compiled
        call (the per-step path)."""
        self._one_network()
        out = kernels.mlp_row(obs, self.row_weights, self.row_biases)
        return kernels.gaussian_action(out, noise, self.log_std_min, self.log_std_max, low, high)

    def mean_act(self, points: np.ndarray) -> np.ndarray:
        """The mean of model 0's μ over points (K, obs_dim), unclipped, in one compiled call (the per-step
        path of a policy on a filter's posterior points)."""
        self._one_network()
        return kernels.mean_mlp_rows(points, self.row_weights, self.row_biases, self.act_dim)

    def _one_network(self) -> None:
        if self.members != 1:
            raise RailError("the per-step path serves one network; an ensemble policy acts through __call__")


class NumpyDiscriminator:
    """d(s, a) of model 0 on a block of rows, clipped like the torch module."""

    def __init__(self, disc: Discriminator) -> None:
        act_dim = disc.net.sizes[0] - len(disc.z.mean)
        # the action passes through unscaled: mean 0, std 1 on its inputs
        mean = np.concatenate([disc.z.mean.numpy(), np.zeros(act_dim, np.float32)])
        std = np.concatenate([disc.z.std.numpy(), np.ones(act_dim, np.float32)])
        self.layers_2d = _fold_zscore(disc.net.numpy_layers(), mean, std)
        self.clip = disc.clip

    def __call__(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """d(s, a) for rows obs (T, obs_dim), action (T, act_dim): (T,) float64."""
        x = np.concatenate([obs, action], axis=1).astype(np.float32)
        logit = _forward_2d(self.layers_2d, x)[:, 0].astype(np.float64)
        return np.clip(1.0 / (1.0 + np.exp(-logit)), self.clip, 1.0 - self.clip)


def _fold_zscore(
    layers: list[tuple[np.ndarray, np.ndarray]], mean: np.ndarray, std: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Model 0's layers as 2-D arrays with (x − mean)/std folded into the first: W/std, b − (mean/std)·W."""
    (w, b), *rest = [(w[0], b[0, 0]) for w, b in layers]
    w_folded = (w / std[:, None]).astype(np.float32)
    b_folded = (b - (mean / std) @ w).astype(np.float32)
    return [(w_folded, b_folded), *rest]


def _forward_2d(layers: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """x (in,) or (T, in) through 2-D layers."""
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < last:
            np.maximum(x, 0.0, out=x)
    return x
