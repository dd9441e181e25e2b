"""(Weighted) BC of a stack of 5×256 Gaussian policies on rows of a TrainingSet: the methods' shared body."""

from __future__ import annotations

import numpy as np

from rail.config import PolicyConfig
from rail.errors import RailError
from rail.methods.bc import BCSettings, train_bc
from rail.methods.losses import bc_weights, sampling_weights
from rail.methods.offline import Fitted, TrainingSet
from rail.models.nets import GaussianPolicy


def new_policy(train: TrainingSet, cfg: PolicyConfig, seeds: list[int], members: int = 1) -> GaussianPolicy:
    return GaussianPolicy(
        members=members,
        n_models=len(seeds),
        obs_dim=train.data.obs.shape[1],
        act_dim=train.data.action.shape[1],
        hidden=cfg.hidden,
        seeds=list(seeds),
        obs_mean=train.density.obs_mean,
        obs_std=train.density.obs_std,
        log_std_min=cfg.log_std_min,
        log_std_max=cfg.log_std_max,
    )


def clone(
    train: TrainingSet,
    mask: np.ndarray,
    weights: np.ndarray | None,
    cfg: PolicyConfig,
    *,
    seeds: list[int],
    desc: str,
    weighting: str = "sample",
) -> Fitted:
    """BC on the rows in `mask`; `weights` (seeds, rows in mask) enter as `weighting` says, or None."""
    rows = np.flatnonzero(mask)
    return clone_rows(
        train,
        train.data.obs[rows],
        train.data.action[rows],
        weights,
        cfg,
        seeds=seeds,
        desc=desc,
        weighting=weighting,
    )


def clone_rows(
    train: TrainingSet,
    obs: np.ndarray,
    action: np.ndarray,
    weights: np.ndarray | None,
    cfg: PolicyConfig,
    *,
    seeds: list[int],
    desc: str,
    weighting: str = "sample",
    members: int = 1,
) -> Fitted:
    """BC on the given (obs, action) rows (e.g. with made-up ones), states z-scored by train's density; with
    `members` > 1 every seed is an ensemble of that many policies."""
    policy = new_policy(train, cfg, seeds, members)
    log = train_bc(
        policy, obs, action, weights=weights, settings=bc_settings(cfg, weighting), seed=seeds[0], desc=desc
    )
    return Fitted(policy, log, len(obs), None)


def with_seed_rows(
    obs: np.ndarray,
    action: np.ndarray,
    weights: np.ndarray,
    seed_obs: np.ndarray,
    seed_action: np.ndarray,
    seed_weights: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows every seed shares, with per-seed sampling weights (N, R), then each seed's own rows: seed k's
    (seed_obs[k], seed_action[k]) at seed_weights[k], at 0 for the other seeds (which have their own)."""
    n, count = seed_weights.shape
    own = np.zeros((n, n * count))
    for k in range(n):
        own[k, k * count : (k + 1) * count] = seed_weights[k]
    return (
        np.concatenate([obs, seed_obs.reshape(n * count, -1)]),
        np.concatenate([action, seed_action.reshape(n * count, -1)]),
        np.concatenate([weights, own], axis=1),
    )


def bc_settings(cfg: PolicyConfig, weighting: str = "sample") -> BCSettings:
    return BCSettings(
        steps=cfg.steps,
        batch_size=cfg.batch_size,
        lr=cfg.lr,
        weighting=weighting,
        log_every=cfg.log_every,
        precision=cfg.precision,
    )


def weighted_clone(
    train: TrainingSet, discriminator: str, weighting: str, cfg: PolicyConfig, *, seeds: list[int], desc: str
) -> Fitted:
    """BC on D_O with w = d/(1 − d) of `discriminator`: multiply / normalize enter w into the loss, sample
    draws minibatches ∝ w (the paper), capped ∝ min(w, cap), filter uniformly from the rows with d > filter_d."""
    if discriminator not in train.d:
        raise RailError(f"{desc}: needs the {discriminator!r} discriminator's output; train it first")
    d = train.d[discriminator]
    if d.shape[0] != len(seeds):
        raise RailError(
            f"{desc}: the {discriminator!r} discriminator has {d.shape[0]} seeds, not {len(seeds)}"
        )
    weights = bc_weights(d[:, train.train])
    mode = weighting
    if weighting in ("capped", "filter"):  # both draw minibatches ∝ transformed weights
        weights = sampling_weights(weights, weighting, cap=cfg.weight_cap, filter_d=cfg.filter_d)
        mode = "sample"
    fitted = clone(train, train.train, weights, cfg, seeds=seeds, desc=desc, weighting=mode)
    return Fitted(fitted.policy, fitted.log, fitted.rows, weighting)
