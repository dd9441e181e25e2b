"""State densities p_X^GMM(s) on z-scored states, and the inclusion probability P_X(s) built from them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rail.errors import RailError


@dataclass(frozen=True)
class GMMDensity:
    """A fitted full-covariance mixture, kept as arrays: log-density from stacked Cholesky factors."""

    log_weights: np.ndarray  # (K,)
    means: np.ndarray  # (K, d)
    precisions_cholesky: np.ndarray  # (K, d, d), as scikit-learn stores them

    def log_density(self, z: np.ndarray) -> np.ndarray:
        """log p(z) for z (n, d), float64; equal to `GaussianMixture.score_samples`."""
        z = np.asarray(z, dtype=np.float64)
        d = self.means.shape[1]
        log_det = np.log(np.diagonal(self.precisions_cholesky, axis1=1, axis2=2)).sum(axis=1)  # (K,)
        y = (
            np.einsum("nd,kde->kne", z, self.precisions_cholesky)
            - np.einsum("kd,kde->ke", self.means, self.precisions_cholesky)[:, None, :]
        )
        log_gauss = -0.5 * (d * math.log(2 * math.pi) + (y**2).sum(axis=2)) + log_det[:, None]  # (K, n)
        return _logsumexp(log_gauss + self.log_weights[:, None], axis=0)


def _logsumexp(x: np.ndarray, axis: int) -> np.ndarray:
    top = x.max(axis=axis, keepdims=True)
    return (top + np.log(np.exp(x - top).sum(axis=axis, keepdims=True))).squeeze(axis)


def fit_gmm(
    z: np.ndarray, *, components: list[int], seed: int, reg_covar: float, name: str
) -> tuple[GMMDensity, dict]:
    """Fit one GMM per candidate K and keep the lowest BIC (a single candidate is simply that K)."""
    # imported here, not above: with scipy.stats it adds seconds to the start of every stage's process
    from sklearn.mixture import GaussianMixture

    best: tuple[float, GaussianMixture] | None = None
    bics: dict[int, float] = {}
    for k in components:
        if k > len(z):
            raise RailError(
                f"params.yaml: field 'density.components': K={k} exceeds the {len(z)} states of {name}"
            )
        gmm = GaussianMixture(
            n_components=k, covariance_type="full", reg_covar=reg_covar, random_state=seed, max_iter=200
        )
        try:
            gmm.fit(z)
        except ValueError as exc:  # ill-defined (singular) covariance
            raise RailError(
                f"GMM for {name} with K={k} is degenerate ({exc}); raise 'density.reg_covar' or lower "
                "'density.components'"
            ) from None
        bics[k] = float(gmm.bic(z))
        if best is None or bics[k] < best[0]:
            best = (bics[k], gmm)
    assert best is not None
    gmm = best[1]
    density = GMMDensity(np.log(gmm.weights_), gmm.means_.copy(), gmm.precisions_cholesky_.copy())
    return density, {"components": int(gmm.n_components), "bic": bics, "converged": bool(gmm.converged_)}


@dataclass(frozen=True)
class InclusionTable:
    """P_X(s) = min(1, F_X(log p_X(s)) / α), F_X the empirical CDF of log p_X over X's held-out states."""

    sorted_log_density: np.ndarray  # (m,) ascending
    alpha: float

    def probability(self, log_density: np.ndarray) -> np.ndarray:
        rank = np.searchsorted(self.sorted_log_density, log_density, side="right")
        return np.minimum(1.0, rank / len(self.sorted_log_density) / self.alpha)


def zscore_stats(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std per dimension; a constant dimension keeps std 1 so that it stays finite."""
    mean, std = obs.mean(axis=0), obs.std(axis=0)
    return mean.astype(np.float32), np.where(std > 1e-8, std, 1.0).astype(np.float32)
