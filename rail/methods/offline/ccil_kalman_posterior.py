"""ccil-kalman's policy and estimator, the policy acting with its mean action over the filter's posterior
(issue 15, beyond the paper): `bc-kalman-posterior`'s acting rule on CCIL's policy. A seed-paired difference
to `ccil-kalman` is the acting rule's effect alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rail.config import PolicyConfig, _check
from rail.methods.offline import Fitted, TrainingSet, bc_kalman_posterior, ccil_kalman
from rail.models.dynamics import DynamicsSettings

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings:
    ccil_kalman: ccil_kalman.Settings = field(default_factory=ccil_kalman.Settings)
    # [decision] as bc-kalman-posterior's, chosen there (docs/kalman.md)
    posterior_spread: float = 1.5

    def __post_init__(self) -> None:
        _check(self.posterior_spread > 0, "posterior_spread", "must be > 0")


def dynamics_settings(options: Settings, env_id: str, where: str) -> DynamicsSettings:
    return ccil_kalman.dynamics_settings(options.ccil_kalman, env_id, where)


def filter_dynamics_settings(options: Settings) -> DynamicsSettings:
    return ccil_kalman.filter_dynamics_settings(options.ccil_kalman)


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    fitted = ccil_kalman.fit(
        train, cfg, seeds=seeds, weighting=weighting, options=options.ccil_kalman, desc=desc
    )
    return bc_kalman_posterior.on_posterior(fitted, options.posterior_spread)
