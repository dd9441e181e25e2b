"""CCIL's policy acting on a Kalman estimate whose process model is the env's own simulator (issue 15).

ccil-kalman's estimator predicts the velocities with a dynamics model learned from D_O. A probe that gave the
same filter the MuJoCo model itself as its process model, and trusted it more, lifted ccil-kalman's policies
from 85.5 / 54.9 to 94.6 / 72.2 at `raw` σ = 0.1 / 0.2 (seeds 0–4, tuning episodes, docs/kalman.md): the
learned model's error is what the estimate loses most. This row assumes what learning from demonstrations
does not: the robot's model (its MJCF), as a real robot's state estimator would have it. The policy is
CCIL's (a seed-paired difference to `ccil-kalman` is the process model's effect); positions still follow the
kinematic rule; the velocities' process noise is the simulator's own error on clean held-out transitions
times `process_noise_scale`, its Jacobian forward differences (one simulator step per state dim and step).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rail.config import PolicyConfig, _check
from rail.methods.offline import Fitted, TrainingSet, bc_kalman, ccil, ccil_kalman
from rail.models.kalman import KalmanSpec, fit_kalman

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings:
    ccil: ccil.Settings = field(default_factory=ccil.Settings)  # the labels and their dynamics model
    min_rate: float = 0.01  # the slowest rate at which the σ estimate follows the innovations
    # [decision] the factor on the simulator's error on clean transitions (which the rows at a velocity clip
    # dominate: elsewhere it is exact). Chosen on tuning episodes, not the protocol's: 0.1 / 0.3 / 1 scored
    # 84.6 / 83.0 / 82.6 at raw σ = 0.1 and 69.3 / 77.9 / 63.9 at σ = 0.2 (docs/kalman.md)
    process_noise_scale: float = 0.3

    def __post_init__(self) -> None:
        _check(0 < self.min_rate <= 1, "min_rate", "must be in (0, 1]")
        _check(self.process_noise_scale > 0, "process_noise_scale", "must be > 0")


dynamics_settings = ccil_kalman.dynamics_settings  # CCIL's model (its labels), shared with the `ccil` rows


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    fitted = ccil.fit(train, cfg, seeds=seeds, weighting=weighting, options=options.ccil, desc=desc)
    spec = simulator_filter(train, options, len(seeds))
    return bc_kalman.acting_on(fitted, spec, {"kalman": bc_kalman.measured(spec)})


def simulator_filter(train: TrainingSet, options: Settings, n_seeds: int) -> KalmanSpec:
    """The Kalman estimator of train's env with its simulator as the process model, for `n_seeds` policies."""
    return fit_kalman(
        train.data,
        train.train,
        None,
        min_rate=options.min_rate,
        q_scale=options.process_noise_scale,
        n_seeds=n_seeds,
    )
