"""ccil-kalman-posterior's average over the filter's posterior from one antithetic pair of drawn points per
step instead of the 2d cubature points (issue 15, beyond the paper): 2 policy evaluations per step instead of
22 on Hopper, the cost an online step can afford (rail.models.kalman.PosteriorPairs). The policy and the
estimator are ccil-kalman's: a seed-paired difference to `ccil-kalman-posterior` is the cheaper rule's cost.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rail.config import PolicyConfig, _check
from rail.methods.offline import Fitted, TrainingSet, bc_kalman_posterior, ccil_kalman
from rail.methods.offline.ccil_kalman_posterior import (  # ccil-kalman's models, trained once for all three
    dynamics_settings,
    filter_dynamics_settings,
)

DISCRIMINATOR = None
__all__ = ["DISCRIMINATOR", "Settings", "dynamics_settings", "filter_dynamics_settings", "fit"]


@dataclass(frozen=True)
class Settings:
    ccil_kalman: ccil_kalman.Settings = field(default_factory=ccil_kalman.Settings)
    # [decision] c as the cubature rule's, where the same tuning probe found it as good for the pair
    # (bc-expert's policies, tuning episodes, raw σ = 0.1 / 0.2: c = 1 / 1.5 / 2 scored 86.5 / 88.7 / 89.6
    # and 60.2 / 68.8 / 60.8, the cubature points at 1.5 94.4 / 67.3, μ(x̂) 71.8 / 49.4; docs/kalman.md)
    posterior_spread: float = 1.5
    # [decision] m pairs per step: 1 / 2 / 4 scored 88.7 / 88.0 / 87.8 and 68.8 / 71.0 / 66.8 there, so
    # one; one drawn point without its twin scored 69.3 / 53.0, no better than μ(x̂)
    posterior_pairs: int = 1

    def __post_init__(self) -> None:
        _check(self.posterior_spread > 0, "posterior_spread", "must be > 0")
        _check(self.posterior_pairs >= 1, "posterior_pairs", "must be ≥ 1")


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    fitted = ccil_kalman.fit(
        train, cfg, seeds=seeds, weighting=weighting, options=options.ccil_kalman, desc=desc
    )
    return bc_kalman_posterior.on_posterior(fitted, options.posterior_spread, options.posterior_pairs)
