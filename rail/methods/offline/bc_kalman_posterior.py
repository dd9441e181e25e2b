"""bc-kalman's policy and estimator, the policy acting with its mean action over the filter's posterior
(issue 15, beyond the paper).

bc-kalman's policy acts on the estimate x̂ alone, as if it were the state. The filter also says how unsure it
is (P), and the expert's action at an uncertain state is best guessed, for a squared error, by the expected
action E_{x ~ N(x̂, P)}[μ(x)], not by μ(x̂): a policy cloned from 8 demonstrations turns sharply between
nearby states, and the average over the states the robot may be in stays away from the wrong turns. The
average is the cubature rule's over 2d points (rail.models.kalman.PosteriorPoints). The policy and the
estimator are bc-kalman's (the same seeds and models): a seed-paired difference to `bc-kalman` is the
acting rule's effect alone. Nothing is told σ.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from rail.config import PolicyConfig, _check
from rail.methods.offline import Fitted, TrainingSet, bc_kalman
from rail.models.dynamics import DynamicsSettings

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings:
    kalman: bc_kalman.Settings = field(default_factory=bc_kalman.Settings)  # the filter and its process model
    # [decision] c, the points' spread in units of the posterior's own: the filter is overconfident in
    # closed loop (its process noise is ×16 the clean error, and still too little), so the average is taken
    # wider. Chosen on tuning episodes, not the protocol's, with P's Cholesky columns: c = 1 / 1.5 / 2 / 3
    # scored 79.3 / 87.4 / 90.2 / 77.6 at raw σ = 0.1 and 60.0 / 65.3 / 65.7 / 40.1 at 0.2 (μ(x̂): 71.8 /
    # 49.4); 1.5 for its margin from the fall at 3. On P's principal axes, used here: 91.6 / 68.8 (docs/kalman.md)
    posterior_spread: float = 1.5

    def __post_init__(self) -> None:
        _check(self.posterior_spread > 0, "posterior_spread", "must be > 0")


def filter_dynamics_settings(options: Settings) -> DynamicsSettings:
    return options.kalman.dynamics


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    fitted = bc_kalman.fit(train, cfg, seeds=seeds, weighting=weighting, options=options.kalman, desc=desc)
    return on_posterior(fitted, options.posterior_spread)


def on_posterior(fitted: Fitted, spread: float, pairs: int = 0) -> Fitted:
    """`fitted` (a policy on a Kalman estimator) acting on points of its estimator's posterior instead: the
    cubature points, or `pairs` antithetic pairs drawn per step."""
    estimator = dataclasses.replace(fitted.estimator, posterior_spread=spread, posterior_pairs=pairs)
    return dataclasses.replace(fitted, estimator=estimator)
