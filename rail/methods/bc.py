"""(Weighted) behaviour cloning of a stack of Gaussian policies: min E_{D}[−w(s,a) · log π(a|s)].

Every model of the stack draws its own minibatch indices; with `sample`, indices are drawn ∝ w of that model
(inverse-CDF search, O(B log M) per step) and the loss is the plain mean.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from rail.errors import RailError
from rail.methods.losses import weighted_nll
from rail.models.nets import GaussianPolicy


@dataclass(frozen=True)
class BCSettings:
    steps: int
    batch_size: int
    lr: float
    weighting: str  # multiply | normalize | sample (ignored without weights)
    log_every: int = 1000
    precision: str = "float32"  # bfloat16: the net's matmuls under CPU autocast; weights, loss, Adam fp32


class IndexSampler:
    """Per-model minibatch indices into M rows: uniform, or ∝ weights (N, M)."""

    def __init__(
        self, n_models: int, n_rows: int, weights: np.ndarray | None, generator: torch.Generator
    ) -> None:
        self.n_models, self.n_rows, self.generator = n_models, n_rows, generator
        self.cdf = None
        if weights is not None:
            cdf = np.cumsum(np.ascontiguousarray(weights, np.float64), axis=1)
            self.cdf = torch.as_tensor(np.ascontiguousarray(cdf / cdf[:, -1:]))

    def __call__(self, batch: int) -> torch.Tensor:
        if self.cdf is None:
            return torch.randint(0, self.n_rows, (self.n_models, batch), generator=self.generator)
        u = torch.rand(self.n_models, batch, generator=self.generator, dtype=torch.float64)
        return torch.searchsorted(self.cdf, u, right=True).clamp_(max=self.n_rows - 1)


def train_bc(
    policy: GaussianPolicy,
    obs: np.ndarray,
    action: np.ndarray,
    *,
    weights: np.ndarray | None,
    settings: BCSettings,
    seed: int,
    desc: str,
    inputs: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> list[dict[str, float]]:
    """Train every model of `policy` on (obs, action) rows; `weights` (N, M) per seed (an ensemble's members
    share their seed's), or None for plain BC. `inputs` maps a minibatch's row indices to the policy's inputs
    when these are drawn afresh each step (a history policy's noisy windows); by default they are obs[idx]."""
    n = policy.net.n_models
    if weights is not None and policy.members > 1:
        weights = np.repeat(weights, policy.members, axis=0)
    if weights is not None and weights.shape != (n, len(obs)):
        raise ValueError(f"weights must be ({n}, {len(obs)}), got {weights.shape}")
    generator = torch.Generator().manual_seed(seed)
    obs_t, act_t = torch.as_tensor(obs), torch.as_tensor(action)
    inputs = inputs or obs_t.__getitem__
    w_t = torch.as_tensor(np.ascontiguousarray(weights, np.float32)) if weights is not None else None
    sample = IndexSampler(n, len(obs), weights if settings.weighting == "sample" else None, generator)
    optimiser = torch.optim.Adam(policy.parameters(), lr=settings.lr, fused=True)
    rows = torch.arange(n)[:, None]
    log: list[dict[str, float]] = []
    running = torch.zeros(n)
    for step in tqdm(range(1, settings.steps + 1), desc=desc, unit="step", leave=False, mininterval=2.0):
        idx = sample(settings.batch_size)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=settings.precision == "bfloat16"):
            nll = -policy.log_prob(inputs(idx), act_t[idx])
        w = w_t[rows, idx] if w_t is not None and settings.weighting != "sample" else None
        loss = weighted_nll(nll, w, settings.weighting)
        optimiser.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimiser.step()
        running += loss.detach()
        if step % settings.log_every == 0 or step == settings.steps:
            count = settings.log_every if step % settings.log_every == 0 else step % settings.log_every
            mean = running / count
            if not torch.isfinite(mean).all():
                raise RailError(
                    f"{desc}: the BC loss became NaN/inf by step {step} (lower the learning rate)"
                )
            log.append(
                {
                    "step": step,
                    "loss": float(mean.mean()),
                    "loss_min": float(mean.min()),
                    "loss_max": float(mean.max()),
                }
            )
            running.zero_()
    return log
