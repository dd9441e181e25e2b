"""bc-expert's policy acting on a Kalman estimate of the state instead of the noisy observation (issue 15).

The policy is bc-expert's (the same rows, settings and seeds, so the same weights): a seed-paired difference
to bc-expert is the estimator's effect alone. The estimator (rail/models/kalman.py) is an extended Kalman
filter whose process model is the robot's kinematics for positions and a dynamics model learned from D_O for
the rest; it is never told σ (it estimates it) and never sees the true state.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from rail.config import PolicyConfig, _check
from rail.methods.offline import Fitted, TrainingSet, bc_expert
from rail.models.dynamics import DynamicsSettings, fit_dynamics
from rail.models.kalman import KalmanSpec, fit_kalman

DISCRIMINATOR = None
# the process model's lr anneals to 0 (CCIL's stays constant), which lowered the held-out velocity error by
# 10-20% in a probe on Hopper; the estimates are only as good as that error
FILTER_ANNEAL = True


def _filter_dynamics() -> DynamicsSettings:
    # every D_O transition (the filter meets states off the demonstrations), no Lipschitz control (its
    # Jacobian is what the filter propagates), 3×256 for ≈ 60k updates at batch 256 on Hopper
    return DynamicsSettings(data="all", lipschitz="none", hidden=[256, 256, 256], epochs=80, batch_size=256)


@dataclass(frozen=True)
class Settings:
    dynamics: DynamicsSettings = field(default_factory=_filter_dynamics)
    min_rate: float = 0.01  # the slowest rate at which the σ estimate follows the innovations
    # [decision] the factor on the process noise measured on clean held-out transitions: a noisy closed loop
    # meets states the model errs on more. Chosen on tuning episodes, not the protocol's (docs/kalman.md)
    process_noise_scale: float = 16.0

    def __post_init__(self) -> None:
        _check(0 < self.min_rate <= 1, "min_rate", "must be in (0, 1]")
        _check(self.process_noise_scale > 0, "process_noise_scale", "must be > 0")


def filter_dynamics_settings(options: Settings) -> DynamicsSettings:
    return options.dynamics


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    fitted = bc_expert.fit(train, cfg, seeds=seeds, weighting=weighting, options=None, desc=desc)
    return with_estimator(fitted, train, options, seeds=seeds, desc=desc)


def with_estimator(
    fitted: Fitted, train: TrainingSet, options: Settings, *, seeds: list[int], desc: str
) -> Fitted:
    """`fitted` acting on a Kalman estimate: its process model trained on `train`, what it measured kept."""
    return acting_on(fitted, *fit_estimator(train, options, seeds=seeds, desc=desc))


def acting_on(fitted: Fitted, spec: KalmanSpec, measured: dict[str, Any]) -> Fitted:
    """`fitted` acting on `spec`'s estimates, with what the estimator measured beside its own extras."""
    return dataclasses.replace(fitted, estimator=spec, extra={**fitted.extra, **measured})


def fit_estimator(
    train: TrainingSet, options: Settings, *, seeds: list[int], desc: str
) -> tuple[KalmanSpec, dict[str, Any]]:
    """The Kalman estimator of train's env, one process model per seed, and what it measured."""
    model = train.filter_dynamics  # the grid's shared model, else this method's own
    if model is None:
        model = fit_dynamics(
            train, options.dynamics, seeds=seeds, desc=f"{desc} filter", anneal=FILTER_ANNEAL
        )
    model.check_dims(train.data.obs.shape[1], train.data.action.shape[1], seeds, desc)
    spec = fit_kalman(
        train.data, train.train, model, min_rate=options.min_rate, q_scale=options.process_noise_scale
    )
    return spec, {"kalman": measured(spec), "filter_dynamics": model.report}


def measured(spec: KalmanSpec) -> dict[str, Any]:
    """What an estimator measured on clean transitions, per step."""
    s = spec.structure
    return {
        "kinematic_error": (s.q_kin**0.5).tolist(),
        "kinematic_error_clipped": (s.q_kin_clipped**0.5).tolist(),
        "velocity_clip": s.v_clip.tolist(),
        "model_error": (s.q_learned**0.5).tolist(),  # per seed and learned dim, held-out
    }
