"""Compiled (numba) kernels for the online per-step path: one call per step instead of dozens of numpy calls.

Between two MuJoCo steps the caches are cold, and the fixed cost of each numpy call dominates on one row:
measured in the run loop, the 5×256 policy took 49 µs through numpy and 14 µs here, the pair of GMM densities
21 µs and 4 µs, a Kalman filter's step on Hopper 281 µs and 57 µs. Results equal the numpy paths to float
rounding (tested). Compiled once, cached on disk.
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
def mean_mlp_rows(points: np.ndarray, weights: tuple, biases: tuple, width: int) -> np.ndarray:
    """The mean over the rows of `points` (K, in) of their first `width` outputs through `mlp_row`."""
    total = np.zeros(width)
    for k in range(points.shape[0]):
        total += mlp_row(points[k], weights, biases)[:width]
    return total / points.shape[0]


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


@njit(cache=True)
def relu_mlp_jacobian_row(
    h: np.ndarray, weights: tuple, biases: tuple, transposed: tuple, n_in: int
) -> tuple[np.ndarray, np.ndarray]:
    """A ReLU MLP's output at one row h and its Jacobian in the first `n_in` inputs: weights[l] (in, out) and
    transposed[l] (out, in) its factor in the back chain, float32 (as the model was trained).

    The chain Wₒᵤₜᵀ D_L W_Lᵀ … D₁ W₁ᵀ runs over the units that are on: each layer's block of Wᵀ between
    the active units is gathered, then one BLAS product (about half of each layer is off, so a quarter of
    the multiply-adds: 2.4× faster than the dense chain for Ant's 18 outputs, even for Hopper's 6)."""
    last = len(weights) - 1
    active = []
    for layer in range(last):
        h = np.maximum(h @ weights[layer] + biases[layer], np.float32(0.0))
        active.append(np.flatnonzero(h > 0))
    on = active[last - 1]
    factor = transposed[last]
    grad = np.empty((factor.shape[0], len(on)), dtype=np.float32)  # ∂y/∂(the last layer's active units)
    for jj in range(len(on)):
        grad[:, jj] = factor[:, on[jj]]
    for layer in range(last - 1, -1, -1):
        factor = transposed[layer]
        rows = active[layer - 1] if layer > 0 else np.arange(n_in)
        block = np.empty((len(on), len(rows)), dtype=np.float32)
        for jj in range(len(on)):
            source = factor[on[jj]]
            for ii in range(len(rows)):
                block[jj, ii] = source[rows[ii]]
        grad, on = grad @ block, rows
    return h @ weights[last] + biases[last], grad


@njit(cache=True)
def ekf_row_step(
    x: np.ndarray,
    P: np.ndarray,
    noise: np.ndarray,
    q: np.ndarray,
    rate: float,
    delta: np.ndarray,
    jac: np.ndarray,
    obs: np.ndarray,
    learned: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    vel_in_learned: np.ndarray,
    kin_rows: np.ndarray,
    dt: float,
    q_kin: np.ndarray,
    q_kin_clipped: np.ndarray,
    v_clip: np.ndarray,
    q_scale: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of `KalmanEstimator.step` for one episode (its docstrings say why): the prediction by Δ̂ and
    the trapezoid rule, the noise estimate at `rate`, the update. `noise` and `q` change in place; returns
    (x, P)."""
    d = x.shape[0]
    x_pred = x.copy()
    F = np.eye(d)
    for k in range(learned.shape[0]):
        x_pred[learned[k]] += delta[k]
        F[learned[k], :] += jac[k, :]
    usable = np.ones(d, dtype=np.bool_)
    for p in range(pos.shape[0]):
        v, v_next = x[vel[p]], x_pred[vel[p]]
        x_pred[pos[p]] = x[pos[p]] + dt / 2 * (v + v_next)
        F[pos[p], :] = kin_rows[p] + dt / 2 * jac[vel_in_learned[p], :]
        clipped = max(abs(v), abs(v_next)) >= v_clip[p] - 3 * np.sqrt(noise[vel[p]])
        q[pos[p]] = q_scale * (q_kin_clipped[p] if clipped else q_kin[p])
        usable[pos[p]] = not clipped
    P_pred = F @ P @ F.T
    innovation = obs - x_pred
    for i in range(d):
        P_pred[i, i] += q[i]
        if usable[i]:
            noise[i] = (1 - rate) * noise[i] + rate * max(innovation[i] ** 2 - P_pred[i, i], 0.0)
    S = P_pred.copy()
    for i in range(d):
        S[i, i] += max(noise[i], 1e-12)
    K = np.linalg.solve(S, P_pred).T  # P S⁻¹, both symmetric
    P_new = P_pred - K @ P_pred
    return x_pred + K @ innovation, (P_new + P_new.T) / 2


# before its Cholesky factor, every variance of P grows by this share of the largest: it keeps a P that
# rounding left barely indefinite factorable, and changes nothing a draw could show
PAIR_JITTER = 1e-9


@njit(cache=True)
def posterior_pairs_row(x: np.ndarray, P: np.ndarray, draws: np.ndarray, spread: float) -> np.ndarray:
    """One episode's `PosteriorPairs` points (2m, d): x̂ + c L ξ_i for the draws ξ (m, d), then their mirrors
    x̂ − c L ξ_i, L the Cholesky factor of P (jittered by PAIR_JITTER)."""
    d, m = x.shape[0], draws.shape[0]
    jittered = P + PAIR_JITTER * np.diag(P).max() * np.eye(d)
    offsets = spread * (draws @ np.ascontiguousarray(np.linalg.cholesky(jittered).T))
    points = np.empty((2 * m, d))
    for i in range(m):
        points[i] = x + offsets[i]
        points[m + i] = x - offsets[i]
    return points
