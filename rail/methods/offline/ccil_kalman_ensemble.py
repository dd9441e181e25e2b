"""ccil-kalman with every seed's policy an ensemble: the mean action of `members` CCIL policies (issue 15).

The spread of ccil-kalman's scores over seeds (41–98 at `raw` σ = 0.1) is the policies', not the filter's:
one policy cloned from 7.6k expert rows is fragile in its own way off the demonstrations. Policies trained
alike from other inits and minibatches err differently there, and their mean action errs less (a probe: the
5 seeds' mean action scored 112 / 102 / 94 at σ = 0 / 0.05 / 0.1 on tuning episodes, its members 95 / 92 / 78
on average; docs/kalman.md). Each member learns CCIL's rows exactly as `ccil` does; the estimator is
ccil-kalman's, so a seed-paired difference to `ccil-kalman` is the ensemble's effect alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rail.config import PolicyConfig, _check
from rail.methods.offline import Fitted, TrainingSet, bc_kalman, ccil, ccil_kalman
from rail.methods.offline._clone import clone_rows

DISCRIMINATOR = None


def _ensemble_filter() -> bc_kalman.Settings:
    # [decision] 32× the measured process noise, not ccil-kalman's 16: the ensemble's best on tuning episodes
    # (evaluation seed 8919, not the protocol's; docs/kalman.md). The process model is ccil-kalman's (shared)
    return bc_kalman.Settings(process_noise_scale=32.0)


@dataclass(frozen=True)
class Settings:
    ccil: ccil.Settings = field(default_factory=ccil.Settings)  # the labels and their dynamics model
    kalman: bc_kalman.Settings = field(default_factory=_ensemble_filter)  # the filter and its process model
    members: int = 5  # [decision] policies per seed; the training cost grows with it (≈ linearly)

    def __post_init__(self) -> None:
        _check(self.members >= 1, "members", "must be >= 1")


# the grid's hooks: CCIL's dynamics model and the filter's process model, as ccil-kalman's (shared with it)
dynamics_settings = ccil_kalman.dynamics_settings
filter_dynamics_settings = ccil_kalman.filter_dynamics_settings


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    obs, action, weights, extra = ccil.expert_and_labels(train, options.ccil, seeds=seeds, desc=desc)
    fitted = clone_rows(
        train, obs, action, weights, cfg, seeds=seeds, desc=desc, weighting="sample", members=options.members
    )
    fitted = Fitted(fitted.policy, fitted.log, ccil.counted_rows(weights), None, extra)
    return bc_kalman.with_estimator(fitted, train, options.kalman, seeds=seeds, desc=desc)
