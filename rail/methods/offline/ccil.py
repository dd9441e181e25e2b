"""CCIL (Ke et al., `personalrobotics/CCIL`): BC on D_E plus corrective labels made with a learned dynamics model.

A label (s*, a) is a state from which, by the model, action a leads back onto the demonstration:
- backward Euler: s* = s_t − f(s_t, a_t), labelled a_t (gen_aug_label.py:60-101);
- noisy action: s* = s_{t+1} − f(s_{t+1}, ã), ã = a_t + N(0, δ²), labelled ã (gen_aug_label.py:103-124).
A label is kept when ‖s* − s_t‖ < ε (utils.py:81-82); BC then learns from D_E and the kept labels.
Each seed has its own dynamics model, so its own labels: the rows of all seeds are stacked, and seed k draws
its minibatches from D_E and its own labels only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from rail.config import PolicyConfig, _check
from rail.errors import RailError
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import clone_rows, with_seed_rows
from rail.models.dynamics import (
    CCIL_DYNAMICS,
    DynamicsModel,
    DynamicsSettings,
    check_transitions,
    dynamics_for,
    fit_dynamics,
)

DISCRIMINATOR = None
LABEL_SEED_OFFSET = 2 << 20  # the action-noise streams: apart from the dynamics model's
CHUNK = 8192  # rows per forward pass of the labelling


@dataclass(frozen=True)
class LabelSettings:
    """One env's labels: CCIL's `aug` group of `config/<env>.yml` (defaults: hopper.yml:26-32)."""

    # backward_euler and backward_euler_fast give the same labels: the Newton solve of backward_euler has
    # Jacobian I (f is evaluated at s_t), so it lands on s_t − f(s_t, a_t) in one step
    kind: Literal["backward_euler", "backward_euler_fast", "noisy_action"] = "backward_euler"
    epsilon: float | None = 10.0  # keep a label when ‖s* − s_t‖ < epsilon; None keeps all (Walker2d)
    num_labels: int = 20  # noisy_action: labels per transition
    delta: float = 1e-5  # noisy_action: std of the action noise
    balance: bool = False  # noisy_action: D_E counted 1 + num_labels times in BC (utils.py:108-110)

    def __post_init__(self) -> None:
        _check(self.epsilon is None or self.epsilon > 0, "epsilon", "must be > 0, or null (no filter)")
        _check(self.num_labels >= 1, "num_labels", "must be >= 1")
        _check(self.delta >= 0, "delta", "must be >= 0")


# CCIL's four MuJoCo configs, the `aug` group (walker2d.yml:32 comments epsilon out: no filter)
CCIL_LABELS: dict[str, LabelSettings] = {
    "Hopper-v5": LabelSettings(),
    "Walker2d-v5": LabelSettings(epsilon=None),
    "Ant-v5": LabelSettings(kind="backward_euler_fast", epsilon=4.0, num_labels=10),
    "HalfCheetah-v5": LabelSettings(kind="noisy_action", epsilon=10.0, balance=True),
}


@dataclass(frozen=True)
class Settings:
    """Per env: its labels and its dynamics model. An entry given in params.yaml replaces CCIL's for that env;
    the envs not given keep CCIL's."""

    labels: dict[str, LabelSettings] = field(default_factory=lambda: dict(CCIL_LABELS))
    dynamics: dict[str, DynamicsSettings] = field(default_factory=lambda: dict(CCIL_DYNAMICS))

    def __post_init__(self) -> None:  # merged here so that a cell's key holds every env's settings
        object.__setattr__(self, "labels", {**CCIL_LABELS, **self.labels})
        object.__setattr__(self, "dynamics", {**CCIL_DYNAMICS, **self.dynamics})


@dataclass(frozen=True)
class Labels:
    """Corrective labels of N models made from L source rows: seed k's label j is (obs[k, j], action[k, j])."""

    obs: np.ndarray  # (N, L, obs_dim)
    action: np.ndarray  # (N, L, act_dim)
    source: np.ndarray  # (L,) the row (of the arrays given) each label was made from
    distance: np.ndarray  # (N, L) ‖s* − s_t‖
    keep: np.ndarray  # (N, L) bool: distance < epsilon


@torch.no_grad()
def _residual(model: DynamicsModel, s: np.ndarray, a: np.ndarray) -> np.ndarray:
    """f(s, a) of every model, in chunks: s (L, obs_dim), the same for all models, a (N, L, act_dim)."""
    n, parts = model.net.n_models, []
    for i in range(0, len(s), CHUNK):
        s_chunk = torch.as_tensor(s[i : i + CHUNK]).expand(n, -1, -1)
        parts.append(model.residual(s_chunk, torch.as_tensor(a[:, i : i + CHUNK])).numpy())
    return np.concatenate(parts, axis=1)


def corrective_labels(
    model: DynamicsModel,
    obs: np.ndarray,
    action: np.ndarray,
    next_obs: np.ndarray,
    settings: LabelSettings,
    seeds: list[int],
    where: str = "ccil",
) -> Labels:
    """CCIL's labels of the transitions (obs, action, next_obs), one set per model, and the ε filter."""
    n = model.net.n_models
    if settings.kind == "noisy_action":
        source = np.repeat(np.arange(len(obs)), settings.num_labels)
        noise = np.stack(
            [
                torch.randn(
                    len(source),
                    action.shape[1],
                    generator=torch.Generator().manual_seed(s + LABEL_SEED_OFFSET),
                ).numpy()
                for s in seeds
            ]
        )
        labelled = (action[source][None] + settings.delta * noise).astype(np.float32)
        start = next_obs[source]
    else:
        source = np.arange(len(obs))
        labelled = np.repeat(action[None], n, axis=0)
        start = obs
    states = start[None] - _residual(model, start, labelled)
    if not np.isfinite(states).all():
        raise RailError(f"{where}: the dynamics model gave NaN/inf residuals while labelling (retrain it)")
    distance = np.linalg.norm(states - obs[source][None], axis=-1)
    keep = np.ones_like(distance, bool) if settings.epsilon is None else distance < settings.epsilon
    return Labels(states.astype(np.float32), labelled, source, distance, keep)


def training_rows(
    obs: np.ndarray, action: np.ndarray, labels: Labels, expert_weight: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """D_E then every model's labels, as rows, and per-model sampling weights (N, rows): D_E at
    `expert_weight`, a model's kept labels at 1, the dropped ones and the other models' at 0."""
    shared = np.full((labels.keep.shape[0], len(obs)), expert_weight)
    return with_seed_rows(obs, action, shared, labels.obs, labels.action, labels.keep.astype(np.float64))


def dynamics_settings(options: Settings, env_id: str, where: str) -> DynamicsSettings:
    return dynamics_for(options.dynamics, env_id, where)


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    return clone_on_labels(train, cfg, options, seeds=seeds, desc=desc)


def clone_on_labels(
    train: TrainingSet, cfg: PolicyConfig, options: Settings, *, seeds: list[int], desc: str, members: int = 1
) -> Fitted:
    """BC on CCIL's rows; with `members` > 1 every seed is an ensemble of that many policies on its rows."""
    obs, action, weights, extra = expert_and_labels(train, options, seeds=seeds, desc=desc)
    fitted = clone_rows(
        train, obs, action, weights, cfg, seeds=seeds, desc=desc, weighting="sample", members=members
    )
    return Fitted(fitted.policy, fitted.log, counted_rows(weights), None, extra)


def expert_and_labels(
    train: TrainingSet, options: Settings, *, seeds: list[int], desc: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """CCIL's BC rows (training_rows) for train's env, made with the grid's shared dynamics model (else one
    of its own), and what it measured."""
    env_id = train.data.env_id
    if env_id not in options.labels:
        raise RailError(f"{desc}: methods.ccil field 'labels' has no entry for {env_id}")
    label_settings = options.labels[env_id]
    model = train.dynamics  # the grid's shared model, else this method's own
    if model is None:
        model = fit_dynamics(train, dynamics_settings(options, env_id, desc), seeds=seeds, desc=desc)
    data = train.data
    rows = np.flatnonzero(train.train & data.is_expert)
    check_transitions(data, rows, desc)  # noisy_action labels start from s_{t+1}
    model.check_dims(data.obs.shape[1], data.action.shape[1], seeds, desc)
    labels = corrective_labels(
        model, data.obs[rows], data.action[rows], data.next_obs[rows], label_settings, seeds, desc
    )
    balance = label_settings.kind == "noisy_action" and label_settings.balance
    expert_weight = 1.0 + label_settings.num_labels if balance else 1.0
    obs, action, weights = training_rows(data.obs[rows], data.action[rows], labels, expert_weight)
    extra = {
        "dynamics": model.report,
        "labels": {
            "made": int(labels.keep.shape[1]),
            "kept": labels.keep.sum(1).tolist(),
            "distance_median": np.median(labels.distance, axis=1).tolist(),
        },
    }
    return obs, action, weights, extra


def counted_rows(weights: np.ndarray) -> int:
    """The rows a seed learns from (weight > 0), on average over the seeds."""
    return round(float((weights > 0).sum(1).mean()))
