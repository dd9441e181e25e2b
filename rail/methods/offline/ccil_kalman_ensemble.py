"""ccil-kalman with every seed's policy an ensemble: the mean action of `members` CCIL policies (issue 15).

The spread of ccil-kalman's scores over seeds (41–98 at `raw` σ = 0.1) is the policies', not the filter's:
one policy cloned from 7.6k expert rows is fragile in its own way off the demonstrations. The hope: policies
trained alike from other inits and minibatches err differently there, and their mean action errs less (a
probe of one such ensemble on tuning episodes scored 112 / 107 / 101 / 77). Each member learns CCIL's rows as
`ccil` does; the estimator is ccil-kalman's process model with 32× (not 16×) process noise. Measured at 10
seeds it is within noise of ccil-kalman at every σ (docs/kalman.md): a measured option, not a remedy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rail.config import PolicyConfig, _check
from rail.methods.offline import Fitted, TrainingSet, bc_kalman, ccil, ccil_kalman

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
    return fit_members(train, cfg, options.ccil, options.kalman, options.members, seeds=seeds, desc=desc)


def fit_members(
    train: TrainingSet,
    cfg: PolicyConfig,
    labels: ccil.Settings,
    kalman: bc_kalman.Settings,
    members: int,
    *,
    seeds: list[int],
    desc: str,
) -> Fitted:
    """`members` policies per seed on CCIL's rows, acting on a filter of `kalman`'s settings."""
    fitted = ccil.clone_on_labels(train, cfg, labels, seeds=seeds, desc=desc, members=members)
    return bc_kalman.with_estimator(fitted, train, kalman, seeds=seeds, desc=desc)
