"""The offline data D_O = D_E ∪ D_S of one env, as the offline stages see it, with a held-out split."""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rail.config import SUPPLEMENTARY_TIERS
from rail.data.dataset import check_dims, dataset_paths, read_dataset
from rail.envs import make_env
from rail.errors import RailError


@dataclass(frozen=True)
class OfflineData:
    """Rows of every tier, expert first. `tier` indexes `tiers`; `episode` is unique across tiers; the rows of
    an episode are contiguous and in step order, its last row carries `terminated` or `truncated`."""

    obs: np.ndarray  # (M, obs_dim) float32
    action: np.ndarray  # (M, act_dim) float32
    tier: np.ndarray  # (M,) int8
    episode: np.ndarray  # (M,) int64
    tiers: list[str]
    fingerprint: str  # sha256 of the Parquet files read, to detect stale downstream models
    next_obs: np.ndarray  # (M, obs_dim) float32: the observation after each row's action
    terminated: np.ndarray  # (M,) bool: the env reached a terminal state at this row
    truncated: np.ndarray  # (M,) bool: the episode was cut after this row (time limit or end of data)
    env_id: str
    folder: str  # where it was read from, for messages

    @property
    def is_expert(self) -> np.ndarray:
        return self.tier == 0

    def __len__(self) -> int:
        return len(self.obs)


def load_offline(folder: Path, env_id: str) -> OfflineData:
    """Read `expert` and every supplementary tier present in `folder` (a `demos` output)."""
    if not dataset_paths(folder, "expert")[0].exists():
        raise RailError(f"{folder}: no expert.parquet: run the demos stage first (`dvc repro demos`)")
    env = make_env(env_id)
    tiers = ["expert"] + [t for t in SUPPLEMENTARY_TIERS if dataset_paths(folder, t)[0].exists()]
    if len(tiers) == 1:
        raise RailError(
            f"{folder}: no supplementary tier (D_S is empty); see demos.supplementary_transitions"
        )
    digest = hashlib.sha256()
    parts, offset = [], 0
    for index, tier in enumerate(tiers):
        data, info = read_dataset(folder, tier)
        check_dims(
            info,
            env.observation_space.shape[0],
            env.action_space.shape[0],
            str(dataset_paths(folder, tier)[1]),
        )
        if info.env_id != env_id:
            raise RailError(
                f"{dataset_paths(folder, tier)[1]}: field 'env_id' is {info.env_id}, expected {env_id}"
            )
        digest.update(dataset_paths(folder, tier)[0].read_bytes())
        parts.append((data, np.full(len(data), index, np.int8), data.episode.astype(np.int64) + offset))
        offset += data.n_episodes
    return OfflineData(
        obs=np.concatenate([p[0].obs for p in parts]),
        action=np.concatenate([p[0].action for p in parts]),
        tier=np.concatenate([p[1] for p in parts]),
        episode=np.concatenate([p[2] for p in parts]),
        tiers=tiers,
        fingerprint=digest.hexdigest(),  # the Parquet bytes: reading more columns leaves it as it was
        next_obs=np.concatenate([p[0].next_obs for p in parts]),
        terminated=np.concatenate([p[0].terminated for p in parts]),
        truncated=np.concatenate([p[0].truncated for p in parts]),
        env_id=env_id,
        folder=str(folder),
    )


def holdout_mask(data: OfflineData, fraction: float, seed: int) -> np.ndarray:
    """Whole episodes held out per tier (at least one per tier), for measurement only."""
    rng = np.random.default_rng(seed)
    held = np.zeros(len(data), dtype=bool)
    for index in range(len(data.tiers)):
        episodes = np.unique(data.episode[data.tier == index])
        n = min(len(episodes) - 1, max(1, math.ceil(fraction * len(episodes))))
        if n <= 0:
            raise RailError(
                f"tier {data.tiers[index]} has {len(episodes)} episode(s): too few to hold one out"
            )
        held |= np.isin(data.episode, rng.choice(episodes, size=n, replace=False))
    return held
