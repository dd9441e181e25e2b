"""Shared fixtures: a single-threaded torch, the agents folder (skipping where it is absent), tiny configs,
a two-node Ray cluster."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from rail.config import DemosConfig, TrainConfig, ZooConfig
from rail.models.nets import GaussianPolicy

REPO = Path(__file__).resolve().parents[1]
AGENTS_DIR = Path(os.environ.get("RAIL_AGENTS_DIR", REPO.parent / "shared" / "agents"))


@pytest.fixture(autouse=True, scope="session")
def _single_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def agents_dir() -> Path:
    if not (AGENTS_DIR / "tqc").is_dir():
        pytest.skip(
            f"needs the pretrained agents folder {AGENTS_DIR} (../shared/agents; set RAIL_AGENTS_DIR)"
        )
    return AGENTS_DIR


def tiny_demos(**overrides: object) -> DemosConfig:
    """A recipe small enough for a test: a few hundred transitions per tier."""
    base = dict(
        seed=0,
        n_envs=4,
        expert_episodes=2,
        supplementary_transitions={"medium-expert": 400, "medium": 200, "medium-replay": 200, "random": 200},
        zoo=ZooConfig(probe_episodes=1),
        train=TrainConfig(total_steps=400, learning_starts=100, checkpoints=2, eval_episodes=1),
    )
    return DemosConfig(**{**base, **overrides})  # type: ignore[arg-type]


def small_policy(
    obs_dim: int, act_dim: int, hidden: int, seeds: list[int], **z: np.ndarray
) -> GaussianPolicy:
    """A small Gaussian policy; states z-scored by `obs_mean`/`obs_std` if given, else left as they are."""
    return GaussianPolicy(
        n_models=len(seeds),
        obs_dim=obs_dim,
        act_dim=act_dim,
        hidden=[hidden],
        seeds=seeds,
        obs_mean=z.get("obs_mean", np.zeros(obs_dim)),
        obs_std=z.get("obs_std", np.ones(obs_dim)),
        log_std_min=-5,
        log_std_max=2,
    )


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[str]:
    """The address of a real two-node Ray cluster on this machine (1 CPU per node), stopped after the session."""
    pytest.importorskip("ray", reason="needs the ray package (pip install -r requirements.lock)")
    from tests.ray_cluster import two_node_cluster

    with two_node_cluster() as address:
        yield address


def transition(*, kappa: float = 0.5, reward: float = 0.0, obs_dim: int = 1, act_dim: int = 1, **changes):
    """One step as an online learner sees it (rail.methods.online.Transition), zeros unless changed."""
    from rail.methods.online import Transition

    fields = dict(
        obs=np.zeros(obs_dim, np.float32),
        sampled_action=np.zeros(act_dim),
        action=np.zeros(act_dim),
        kappa=kappa,
        shifted=False,
        counted=False,
        triggered=False,
        reward=reward,
        next_obs=np.zeros(obs_dim, np.float32),
        terminated=False,
        truncated=False,
    )
    return Transition(**(fields | changes))
