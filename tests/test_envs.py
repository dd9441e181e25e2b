from __future__ import annotations

import numpy as np
import pytest

from rail.config import ENV_IDS
from rail.envs import (
    D4RL_REFERENCE,
    ObservationNoise,
    action_names,
    d4rl_score,
    dataset_score,
    make_env,
    observation_names,
)
from rail.errors import RailError


def test_d4rl_score_maps_the_reference_returns_to_0_and_100() -> None:
    for env_id, (random, expert) in D4RL_REFERENCE.items():
        assert d4rl_score(env_id, random) == pytest.approx(0.0)
        assert d4rl_score(env_id, expert) == pytest.approx(100.0)
    assert d4rl_score("Hopper-v5", 1607.0137) == pytest.approx(50.0, abs=1e-4)
    assert dataset_score(np.array([10.0, 20.0]), 10.0, 30.0) == pytest.approx([0.0, 50.0])


def test_unknown_env_is_refused() -> None:
    with pytest.raises(RailError, match="unknown env 'Humanoid-v5'"):
        make_env("Humanoid-v5")


@pytest.mark.parametrize(
    ("env_id", "obs_dim", "act_dim"),
    [("Hopper-v5", 11, 3), ("HalfCheetah-v5", 17, 6), ("Walker2d-v5", 17, 6), ("Ant-v5", 27, 8)],
)
def test_envs_have_the_d4rl_shapes_and_named_dimensions(env_id: str, obs_dim: int, act_dim: int) -> None:
    assert env_id in ENV_IDS
    env = make_env(env_id)
    assert env.observation_space.shape == (obs_dim,)
    assert env.action_space.shape == (act_dim,)
    names = observation_names(env)
    assert len(names) == obs_dim and len(set(names)) == obs_dim
    assert names[0].startswith("qpos:") and names[-1].startswith("qvel:")
    assert len(action_names(env)) == act_dim


def noise_samples(
    space: str, sigma: float, obs_std: np.ndarray | None, seed: int, n: int = 4000
) -> np.ndarray:
    env = ObservationNoise(make_env("Hopper-v5"), sigma=sigma, space=space, obs_std=obs_std)  # type: ignore[arg-type]
    out = []
    obs, info = env.reset(seed=seed)
    out.append(obs - info["true_obs"])
    for _ in range(n - 1):
        obs, _, terminated, truncated, info = env.step(np.zeros(3))
        out.append(obs - info["true_obs"])
        if terminated or truncated:
            obs, info = env.reset()
    return np.asarray(out)


def test_std_noise_scales_each_dimension_by_its_data_std() -> None:
    obs_std = np.linspace(0.05, 2.0, 11)
    noise = noise_samples("std", 0.1, obs_std, seed=3)
    np.testing.assert_allclose(noise.std(axis=0), 0.1 * obs_std, rtol=0.08)
    np.testing.assert_allclose(noise.mean(axis=0), 0.0, atol=0.1 * obs_std.max() * 0.1)


def test_raw_noise_has_sigma_in_every_dimension() -> None:
    noise = noise_samples("raw", 0.2, None, seed=4)
    np.testing.assert_allclose(noise.std(axis=0), 0.2, rtol=0.08)


def test_noise_is_seeded_and_sigma_zero_is_the_clean_env() -> None:
    obs_std = np.ones(11)
    a, b = noise_samples("std", 0.1, obs_std, seed=5, n=50), noise_samples("std", 0.1, obs_std, seed=5, n=50)
    c = noise_samples("std", 0.1, obs_std, seed=6, n=50)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all(noise_samples("raw", 0.0, None, seed=5, n=50) == 0)


def test_noise_does_not_touch_the_simulator() -> None:
    clean, noisy = (
        make_env("Hopper-v5"),
        ObservationNoise(make_env("Hopper-v5"), sigma=0.5, space="raw", seed=1),
    )
    obs_clean, _ = clean.reset(seed=9)
    _, info = noisy.reset(seed=9)
    np.testing.assert_array_equal(obs_clean, info["true_obs"])
    for _ in range(20):
        obs_clean, *_ = clean.step(np.full(3, 0.3))
        _, _, _, _, info = noisy.step(np.full(3, 0.3))
    np.testing.assert_array_equal(obs_clean, info["true_obs"])


def test_std_noise_needs_a_matching_std_vector() -> None:
    with pytest.raises(RailError, match=r"obs_std of shape \(11,\)"):
        ObservationNoise(make_env("Hopper-v5"), sigma=0.1, space="std", obs_std=np.ones(3))
    with pytest.raises(RailError, match="unknown noise space"):
        ObservationNoise(make_env("Hopper-v5"), sigma=0.1, space="log")  # type: ignore[arg-type]
