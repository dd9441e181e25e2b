"""Compiled (numba) kernels for the online per-step path: one call per step instead of dozens of numpy calls.

Between two MuJoCo steps the caches are cold, and the fixed cost of each numpy call dominates on one row:
measured in the run loop, the 5×256 policy took 49 µs through numpy and 14 µs here, the pair of GMM densities
21 µs and 4 µs. Results equal the numpy paths to float rounding (tested). Compiled once, cached on disk.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def mlp_row(x: np.ndarray, weights: tuple, biases: tuple) -> np.ndarray:
    """One row through dense layers with ReLU between them: weights[l] (in, out), biases[l] (out,), float32."""
    h = x.astype(np.float32)
    last = len(weights) - 1
    for layer in range(last + 1):
        w = weights[layer]
        out = biases[layer].copy()
        for i in range(w.shape[0]):  # out += h[i]·w[i, :]: contiguous rows, vectorised over the outputs
            if h[i] != 0.0:  # after a ReLU, many are
                for j in range(w.shape[1]):
                    out[j] += h[i] * w[i, j]
        if layer < last:
            for j in range(out.shape[0]):
                out[j] = max(out[j], np.float32(0.0))
        h = out
    return h


@njit(cache=True)
def gaussian_action(
    out: np.ndarray,
    noise: np.ndarray,
    log_std_min: float,
    log_std_max: float,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """μ + σ·noise from a policy head out = (μ, log σ), log σ clamped as in training, clipped to [low, high]."""
    act_dim = noise.shape[0]
    action = np.empty(act_dim)
    for j in range(act_dim):
        log_std = min(max(out[act_dim + j], log_std_min), log_std_max)
        action[j] = min(max(out[j] + np.exp(log_std) * noise[j], low[j]), high[j])
    return action


@njit(cache=True)
def paired_log_density(
    obs: np.ndarray, prec: np.ndarray, shift: np.ndarray, const: np.ndarray
) -> tuple[float, float]:
    """log p of two K-component Gaussian mixtures at one row from their folded factors (see `_PairedGMM`):
    y = obs·prec − shift, row k of y has d entries, log p = logsumexp_k(const[m, k] − ‖y_k‖²) per mixture m."""
    y = -shift
    for i in range(prec.shape[0]):
        for j in range(prec.shape[1]):
            y[j] += obs[i] * prec[i, j]
    n_mix, k = const.shape
    d = y.shape[0] // (n_mix * k)
    result = np.empty(n_mix)
    for m in range(n_mix):
        log_gauss = np.empty(k)
        for c in range(k):
            start = (m * k + c) * d
            square = 0.0
            for i in range(start, start + d):
                square += y[i] * y[i]
            log_gauss[c] = const[m, c] - square
        top = log_gauss.max()  # finite: every mixture has a component of positive weight
        result[m] = top + np.log(np.exp(log_gauss - top).sum())
    return result[0], result[1]
