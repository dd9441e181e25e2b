"""ccil-kalman with its policy trained also on the filter's own estimates (issue 15, beyond the paper).

ccil-kalman's policy learns from clean states, yet acts on estimates whose error (small, slowly varying, a
function of the noise and of the trajectory) it has never seen. Here each demonstration is replayed through
the filter: its recorded actions, its observations plus synthetic noise of a random σ and shape, and the
filter's estimate at every step labelled with the expert's action there. BC on D_E, CCIL's labels and these
rows learns the action for the estimate the policy will be given, over a range of noise it is never told.
The estimator is ccil-kalman's (the same process models and seeds): a seed-paired difference to
`ccil-kalman` is the replayed rows' effect alone. Measured at 10 seeds it is worse (−10.6 ± 6.7 at `raw`
σ = 0.1, seeds collapsing even at σ = 0; docs/kalman.md): a measured option, not a remedy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from tqdm import tqdm

from rail.config import PolicyConfig, _check
from rail.evaluation import EstimatorSpec
from rail.methods.offline import Fitted, TrainingSet, bc_kalman, ccil, ccil_kalman
from rail.methods.offline._clone import clone_rows, with_seed_rows

DISCRIMINATOR = None
REPLAY_STREAM = 3 << 20  # the replays' noise streams: apart from the other seeded draws


@dataclass(frozen=True)
class ReplaySettings:
    draws: int = 32  # noisy replays of every D_E episode
    # [decision] each replay's σ ~ U(0, sigma_max): the policy learns the range, never the test's σ. Chosen
    # with `weight` on tuning episodes (evaluation seed 8919, not the protocol's; docs/kalman.md)
    sigma_max: float = 0.1
    # the noise's shape, taking turns over the replays: raw (isotropic) or std (∝ D_O's spread per dim)
    shapes: list[Literal["raw", "std"]] = field(default_factory=lambda: ["raw", "std"])
    weight: float = 0.2  # [decision] all replayed rows of a seed weigh this times D_E in its minibatches

    def __post_init__(self) -> None:
        _check(self.draws >= 1, "draws", "must be >= 1")
        _check(self.sigma_max >= 0, "sigma_max", "must be >= 0")
        _check(len(self.shapes) >= 1 and set(self.shapes) <= {"raw", "std"}, "shapes", "raw and/or std")
        _check(self.weight > 0, "weight", "must be > 0")


@dataclass(frozen=True)
class Settings:
    ccil: ccil.Settings = field(default_factory=ccil.Settings)  # the labels and their dynamics model
    kalman: bc_kalman.Settings = field(default_factory=bc_kalman.Settings)  # the filter and its process model
    replay: ReplaySettings = field(default_factory=ReplaySettings)


# the grid's hooks: CCIL's dynamics model and the filter's process model, as ccil-kalman's (shared with it)
dynamics_settings = ccil_kalman.dynamics_settings
filter_dynamics_settings = ccil_kalman.filter_dynamics_settings


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    spec, measured = bc_kalman.fit_estimator(train, options.kalman, seeds=seeds, desc=desc)
    obs, action, weights, extra = ccil.expert_and_labels(train, options.ccil, seeds=seeds, desc=desc)
    data, expert = train.data, np.flatnonzero(train.train & train.data.is_expert)
    replay = options.replay
    estimates = replayed_estimates(
        spec,
        data.obs[expert],
        data.action[expert],
        data.episode[expert],
        replay,
        obs_std=train.density.obs_std,
        seeds=seeds,
        desc=f"{desc} replay",
    )
    n, count = estimates.shape[:2]
    replayed_action = np.tile(data.action[expert], (n, replay.draws, 1))  # (n, count, act_dim)
    share = np.full((n, count), replay.weight * len(expert) / count)
    obs, action, weights = with_seed_rows(obs, action, weights, estimates, replayed_action, share)
    fitted = clone_rows(train, obs, action, weights, cfg, seeds=seeds, desc=desc, weighting="sample")
    error = estimates - np.tile(data.obs[expert], (replay.draws, 1))
    extra |= measured | {"replay": {"rows": count, "estimate_error": np.sqrt((error**2).mean(1)).tolist()}}
    return Fitted(fitted.policy, fitted.log, ccil.counted_rows(weights), None, extra, spec)


def replayed_estimates(
    spec: EstimatorSpec,
    obs: np.ndarray,
    action: np.ndarray,
    episode: np.ndarray,
    settings: ReplaySettings,
    *,
    obs_std: np.ndarray,
    seeds: list[int],
    desc: str = "",
) -> np.ndarray:
    """(N seeds, draws · R, obs_dim): seed k's estimates of the R rows (whole episodes, in order) when each
    episode is replayed `draws` times, with its own actions and its observations plus σ · shape · N(0, 1),
    σ ~ U(0, sigma_max) per replay. Estimate j · R + i is of row i in replay j; seed k's noise comes from its
    own stream, so its estimates do not depend on the other seeds of the stack."""
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    lengths = np.diff(np.r_[starts, len(obs)])
    draw = np.repeat(np.arange(settings.draws), len(starts))  # replay b: draw[b] of episode b % episodes
    first, length = np.tile(starts, settings.draws), np.tile(lengths, settings.draws)
    out_row = draw * len(obs) + first
    n, replays, d = len(seeds), len(first), obs.shape[1]
    streams = [np.random.default_rng([REPLAY_STREAM, seed]) for seed in seeds]
    shape = np.stack(
        [{"raw": np.ones(d), "std": obs_std}[settings.shapes[j % len(settings.shapes)]] for j in draw]
    )
    scale = np.stack([g.uniform(0, settings.sigma_max, replays) for g in streams])[..., None] * shape
    estimates = np.zeros((n, settings.draws * len(obs), d), np.float32)
    filtering = spec.start()
    row = first
    for t in tqdm(range(length.max()), desc=desc, unit="step", leave=False, mininterval=2.0):
        alive = t < length
        row, previous = first + np.minimum(t, length - 1), row
        noisy = obs[row] + scale * np.stack([g.standard_normal((replays, d)) for g in streams])
        if t == 0:
            x = filtering.reset(noisy)
        else:
            taken = np.broadcast_to(action[previous], (n, replays, action.shape[1]))
            x = filtering.step(taken, noisy, np.broadcast_to(alive, (n, replays)))
        estimates[:, out_row[alive] + t] = x[:, alive]
    return estimates
