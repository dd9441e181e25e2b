"""CCIL's policy acting on bc-kalman's estimate of the state (issue 15, beyond the paper).

The two remedies act on different errors. The Kalman filter shrinks the observation noise the policy sees
(raw σ = 0.1 on Hopper's joint angles to ≈ 0.01–0.02 rad), but leaves a small, slowly varying estimate error;
CCIL's corrective labels teach the policy to act well a little off the demonstrations, where that error and
the closed loop put it (CCIL is +18 over bc-expert at raw σ = 0.05). The policy is CCIL's (the same labels,
settings and seeds: a seed-paired difference to `ccil` is the estimator's effect, to `bc-kalman` the labels').
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rail.config import PolicyConfig
from rail.methods.offline import Fitted, TrainingSet, bc_kalman, ccil
from rail.models.dynamics import DynamicsSettings

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings:
    ccil: ccil.Settings = field(default_factory=ccil.Settings)  # the labels and their dynamics model
    kalman: bc_kalman.Settings = field(default_factory=bc_kalman.Settings)  # the filter and its process model


def dynamics_settings(options: Settings, env_id: str, where: str) -> DynamicsSettings:
    """CCIL's model, shared with the `ccil` rows."""
    return ccil.dynamics_settings(options.ccil, env_id, where)


def filter_dynamics_settings(options: Settings) -> DynamicsSettings:
    return options.kalman.dynamics


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    fitted = ccil.fit(train, cfg, seeds=seeds, weighting=weighting, options=options.ccil, desc=desc)
    return bc_kalman.with_estimator(fitted, train, options.kalman, seeds=seeds, desc=desc)
