from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from rail.data.imports import read_d4rl, read_minari
from rail.errors import RailError

OBS, ACT = 11, 3


def write_d4rl(
    path: Path, lengths: list[int], *, ends: list[str], next_obs: bool, obs_dim: int = OBS
) -> np.ndarray:
    """A flat D4RL file; `ends` says per episode whether it ends in a terminal or a timeout."""
    rng = np.random.default_rng(0)
    n = sum(lengths)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    for end, last in zip(ends, np.cumsum(lengths) - 1, strict=True):
        (terminals if end == "terminal" else timeouts)[last] = True
    with h5py.File(path, "w") as f:
        f["observations"] = obs
        f["actions"] = rng.uniform(-1, 1, (n, ACT)).astype(np.float32)
        f["rewards"] = np.arange(n, dtype=np.float32)
        f["terminals"], f["timeouts"] = terminals, timeouts
        if next_obs:
            f["next_observations"] = obs + 1
    return obs


def test_d4rl_with_next_observations_keeps_every_row(tmp_path: Path) -> None:
    path = tmp_path / "hopper.hdf5"
    obs = write_d4rl(path, [4, 3, 5], ends=["terminal", "timeout", "timeout"], next_obs=True)
    data, source = read_d4rl(path, obs_dim=OBS, action_dim=ACT)
    assert len(data) == 12 and data.n_episodes == 3
    np.testing.assert_array_equal(data.episode, [0] * 4 + [1] * 3 + [2] * 5)
    np.testing.assert_array_equal(data.step[4:7], [0, 1, 2])
    assert list(np.flatnonzero(data.terminated)) == [3] and list(np.flatnonzero(data.truncated)) == [6, 11]
    np.testing.assert_array_equal(data.next_obs, obs + 1)
    assert source["kind"] == "d4rl" and source["dropped_transitions"] == 0 and len(source["sha256"]) == 64


def test_d4rl_without_next_observations_drops_unknown_successors(tmp_path: Path) -> None:
    path = tmp_path / "hopper.hdf5"
    obs = write_d4rl(path, [4, 3, 5], ends=["terminal", "timeout", "timeout"], next_obs=False)
    data, source = read_d4rl(path, obs_dim=OBS, action_dim=ACT)
    assert source["dropped_transitions"] == 2  # the two timed-out steps
    assert len(data) == 10 and data.n_episodes == 3
    np.testing.assert_array_equal(data.obs[:4], obs[:4])
    np.testing.assert_array_equal(data.next_obs[4:6], obs[5:7])  # within episode 1
    assert list(np.flatnonzero(data.truncated)) == [5, 9] and list(np.flatnonzero(data.terminated)) == [3]
    np.testing.assert_array_equal(data.reward, [0, 1, 2, 3, 4, 5, 7, 8, 9, 10])


def test_d4rl_bad_files(tmp_path: Path) -> None:
    good = tmp_path / "good.hdf5"
    write_d4rl(good, [4, 4], ends=["terminal", "timeout"], next_obs=True)
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(good.read_bytes()[:1500])
    with pytest.raises(RailError, match=r"truncated\.hdf5: not a readable HDF5 file"):
        read_d4rl(truncated, obs_dim=OBS, action_dim=ACT)
    foreign = tmp_path / "foreign.hdf5"
    with h5py.File(foreign, "w") as f:
        f["pixels"] = np.zeros(3)
    with pytest.raises(RailError, match=r"foreign\.hdf5: missing dataset 'observations'"):
        read_d4rl(foreign, obs_dim=OBS, action_dim=ACT)
    with pytest.raises(RailError, match=r"field 'observations' has shape \(8, 11\), the env observes 17"):
        read_d4rl(good, obs_dim=17, action_dim=6)
    with h5py.File(good, "a") as f:
        f["rewards"][2] = np.nan
    with pytest.raises(RailError, match="column 'reward' has 1 NaN/inf"):
        read_d4rl(good, obs_dim=OBS, action_dim=ACT)
    with pytest.raises(RailError, match="file not found"):
        read_d4rl(tmp_path / "absent.hdf5", obs_dim=OBS, action_dim=ACT)


def write_minari(
    folder: Path, lengths: list[int], env_id: str = "Hopper-v5", obs_dim: int = OBS, reward: float = 1.0
) -> None:
    rng = np.random.default_rng(1)
    (folder / "data").mkdir(parents=True)
    with h5py.File(folder / "data" / "main_data.hdf5", "w") as f:
        for i, n in enumerate(lengths):
            g = f.create_group(f"episode_{i}")
            g["observations"] = rng.normal(size=(n + 1, obs_dim))
            g["actions"] = rng.uniform(-1, 1, (n, ACT))
            g["rewards"] = np.full(n, reward)
            g["terminations"] = np.arange(n) == n - 1 if i == 0 else np.zeros(n, bool)
            g["truncations"] = np.zeros(n, bool) if i == 0 else np.arange(n) == n - 1
    meta = {
        "dataset_id": "mujoco/hopper/test-v0",
        "env_spec": json.dumps({"id": env_id}),
        "total_episodes": len(lengths),
    }
    (folder / "data" / "metadata.json").write_text(json.dumps(meta))


def test_minari_folder_is_read_episode_by_episode(tmp_path: Path) -> None:
    write_minari(tmp_path / "ds", [6, 4, 9, 3, 2, 5, 7, 8, 1, 2, 3])  # 11 episodes: numeric, not text, order
    data, source = read_minari(tmp_path / "ds", env_id="Hopper-v5", obs_dim=OBS, action_dim=ACT)
    assert data.n_episodes == 11 and len(data) == 50
    np.testing.assert_allclose(data.episode_returns(), [6, 4, 9, 3, 2, 5, 7, 8, 1, 2, 3])
    assert data.terminated[5] and not data.truncated[5] and data.truncated[9]
    assert source["dataset_id"] == "mujoco/hopper/test-v0"


def test_minari_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(RailError, match="not a Minari dataset folder"):
        read_minari(tmp_path, env_id="Hopper-v5", obs_dim=OBS, action_dim=ACT)
    write_minari(tmp_path / "walker", [3], env_id="Walker2d-v5")
    with pytest.raises(RailError, match="field 'env_spec' names Walker2d-v5, expected Hopper-v5"):
        read_minari(tmp_path / "walker", env_id="Hopper-v5", obs_dim=OBS, action_dim=ACT)
    write_minari(tmp_path / "wide", [3], obs_dim=12)
    with pytest.raises(RailError, match=r"field 'episode_0/observations' has shape \(4, 12\)"):
        read_minari(tmp_path / "wide", env_id="Hopper-v5", obs_dim=OBS, action_dim=ACT)
