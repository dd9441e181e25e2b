"""BC of a history policy: the policy takes the window of its K last noisy observations and the K − 1 actions
between them, and learns from D_E under raw noise of a random σ (issue 15, "estimator vs history policy").

It is the alternative to an estimator (`bc-kalman`: an unchanged policy acting on a Kalman estimate): the
history, and the dynamics that tie it together, are left for the policy to learn from D_E's rows alone. Every
training window is a D_E row's K last observations plus N(0, s²) in raw units, s ~ U[0, sigma_max] per window
(a share `clean` noiseless), drawn afresh at every step, so the policy is never told the test σ. The policy,
its loss, steps, batch and lr are BC's (params.yaml `policy`); only its input differs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from rail.config import PolicyConfig, _check
from rail.methods.bc import train_bc
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import bc_settings
from rail.models.history import HistorySpec, NoisyWindows, window_rows
from rail.models.nets import GaussianPolicy

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings:
    # [decision] the window: 8 steps (64 ms on Hopper) of observations and the actions between them, the
    # horizon over which the filter's trapezoid rule pins the positions down (docs/kalman.md)
    window: int = 8
    past_actions: bool = True
    # [decision] the training noise's range (raw units): beyond the protocol's largest σ = 0.2, as a
    # denoiser's training needs; never the test σ itself
    sigma_max: float = 0.25
    clean: float = 0.25  # the share of noiseless windows, so σ = 0 stays in reach

    def __post_init__(self) -> None:
        _check(self.window >= 1, "window", "must be >= 1")
        _check(self.sigma_max >= 0, "sigma_max", "must be >= 0")
        _check(0 <= self.clean <= 1, "clean", "must be in [0, 1]")


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    data = train.data
    obs_dim, act_dim = data.obs.shape[1], data.action.shape[1]
    spec = HistorySpec(options.window, act_dim if options.past_actions else 0)
    rows = np.flatnonzero(train.train & data.is_expert)
    idx, past = window_rows(data.episode, options.window)
    windows = NoisyWindows(
        torch.as_tensor(data.obs),
        torch.as_tensor(data.action),
        torch.as_tensor(idx[rows]),
        torch.as_tensor(past[rows]),
        spec,
        options.sigma_max,
        options.clean,
        torch.Generator().manual_seed(seeds[0] + 1),  # the noise's stream, apart from the minibatches'
    )
    extra_dims = (options.window - 1) * spec.past_actions  # past actions enter unscaled
    policy = GaussianPolicy(
        n_models=len(seeds),
        obs_dim=spec.input_dim(obs_dim),
        act_dim=act_dim,
        hidden=cfg.hidden,
        seeds=list(seeds),
        obs_mean=np.r_[np.tile(train.density.obs_mean, options.window), np.zeros(extra_dims)],
        obs_std=np.r_[np.tile(train.density.obs_std, options.window), np.ones(extra_dims)],
        log_std_min=cfg.log_std_min,
        log_std_max=cfg.log_std_max,
    )
    log = train_bc(
        policy,
        data.obs[rows],
        data.action[rows],
        weights=None,
        settings=bc_settings(cfg),
        seed=seeds[0],
        desc=desc,
        inputs=windows,
    )
    return Fitted(policy, log, len(rows), None, estimator=spec)
