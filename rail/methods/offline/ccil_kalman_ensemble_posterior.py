"""ccil-kalman-ensemble's policies acting by ccil-kalman-posterior's rule (issue 15, beyond the paper): every
seed's action is the mean over its `members` CCIL policies and over the filter's cubature points.

The two gains are of different kinds: the ensemble averages out how one clone errs off the demonstrations (on
one build it is the strongest row acting on x̂: 110.0 / 100.4 / 84.4 / 56.6 at `raw` σ = 0 / 0.05 / 0.1 /
0.2), and the posterior average how the filter's estimate errs (ccil-kalman 80.3 / 48.3 → 91.4 / 68.0 at σ =
0.1 / 0.2 with the same policies). Nothing was tuned for the pair of them: the filter, its process noise and
the spread are ccil-kalman-posterior's, so a seed-paired difference to it is the ensemble's effect alone, and
to ccil-kalman-ensemble the rule's and the filter's. Cost per step: members × 2d policy evaluations (110 on
Hopper), offline only. The gains add only where the rule helps one policy: on Walker2d it costs one policy
−13.9 at σ = 0.2 and the ensemble −17.8 (docs/kalman.md, "Walker2d on one build").
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rail.config import PolicyConfig, _check
from rail.methods.offline import Fitted, TrainingSet, bc_kalman, bc_kalman_posterior, ccil
from rail.methods.offline.ccil_kalman_ensemble import (  # ccil-kalman's models, trained once for all of them
    dynamics_settings,
    filter_dynamics_settings,
    fit_members,
)

DISCRIMINATOR = None
__all__ = ["DISCRIMINATOR", "Settings", "dynamics_settings", "filter_dynamics_settings", "fit"]


@dataclass(frozen=True)
class Settings:
    ccil: ccil.Settings = field(default_factory=ccil.Settings)  # the labels and their dynamics model
    # [decision] ccil-kalman's filter (16× process noise), not the ensemble's 32×: the spread below was chosen
    # with it, and a posterior twice as wide would move the rule off that choice
    kalman: bc_kalman.Settings = field(default_factory=bc_kalman.Settings)
    members: int = 5  # [decision] as ccil-kalman-ensemble's
    posterior_spread: float = 1.5  # [decision] as ccil-kalman-posterior's, chosen there (docs/kalman.md)

    def __post_init__(self) -> None:
        _check(self.members >= 1, "members", "must be >= 1")
        _check(self.posterior_spread > 0, "posterior_spread", "must be > 0")


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    fitted = fit_members(train, cfg, options.ccil, options.kalman, options.members, seeds=seeds, desc=desc)
    return bc_kalman_posterior.on_posterior(fitted, options.posterior_spread)
