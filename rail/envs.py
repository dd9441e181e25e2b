"""Gymnasium MuJoCo envs, the observation-noise wrapper that induces distribution shift, and D4RL scores."""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import mujoco
import numpy as np

from rail.config import ENV_IDS
from rail.errors import RailError

# Ant keeps the 27-dim observation (no contact forces), as D4RL and the paper's agents saw it.
ENV_KWARGS: dict[str, dict[str, Any]] = {"Ant-v5": {"include_cfrc_ext_in_observation": False}}

# D4RL reference returns (random, expert) for the normalised score.
D4RL_REFERENCE: dict[str, tuple[float, float]] = {
    "Hopper-v5": (-20.272305, 3234.3),
    "HalfCheetah-v5": (-280.178953, 12135.0),
    "Walker2d-v5": (1.629008, 4592.3),
    "Ant-v5": (-325.6, 3879.7),
}

NoiseSpace = Literal["std", "raw"]


def check_env_id(env_id: str) -> None:
    if env_id not in ENV_IDS:
        raise RailError(f"unknown env {env_id!r}; expected one of {list(ENV_IDS)}")


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """The gymnasium `*-v5` env with the project's fixed options (e.g. Ant's 27-dim observation)."""
    check_env_id(env_id)
    return gym.make(env_id, **{**ENV_KWARGS.get(env_id, {}), **kwargs})


def d4rl_score(env_id: str, returns: float | np.ndarray) -> float | np.ndarray:
    """D4RL normalised score: 100 · (R − R_random) / (R_expert − R_random)."""
    check_env_id(env_id)
    random, expert = D4RL_REFERENCE[env_id]
    return 100.0 * (np.asarray(returns, dtype=np.float64) - random) / (expert - random)


def dataset_score(
    returns: float | np.ndarray, random_return: float, expert_return: float
) -> float | np.ndarray:
    """The same normalisation against the random and expert tiers of the dataset actually used."""
    return 100.0 * (np.asarray(returns, dtype=np.float64) - random_return) / (expert_return - random_return)


class ObservationNoise(gym.ObservationWrapper):
    """Adds Gaussian noise to what the policy sees; the simulator state is untouched.

    space `std`: N(0, (σ·std_i)²) per dimension, std_i over the offline data D_O (the default);
    space `raw`: N(0, σ²) in raw units. The true observation is kept in `info["true_obs"]`.
    The noise stream is seeded at construction and re-seeded by `reset(seed=...)`.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        sigma: float,
        space: NoiseSpace,
        obs_std: np.ndarray | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(env)
        if sigma < 0:
            raise RailError(f"observation noise sigma must be >= 0, got {sigma}")
        dim = env.observation_space.shape[0]
        if space == "std":
            if obs_std is None or np.shape(obs_std) != (dim,):
                raise RailError(f"noise space 'std' needs obs_std of shape ({dim},), got {np.shape(obs_std)}")
            scale = sigma * np.asarray(obs_std, dtype=np.float64)
        elif space == "raw":
            scale = np.full(dim, sigma, dtype=np.float64)
        else:
            raise RailError(f"unknown noise space {space!r}; expected 'std' or 'raw'")
        self.sigma, self.space, self.scale = sigma, space, scale
        self.rng = np.random.default_rng(seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        if seed is not None:
            self.rng = np.random.default_rng([seed, 0x5EED])  # a stream apart from the env's own
        obs, info = self.env.reset(seed=seed, options=options)
        return self.observation(obs), {**info, "true_obs": obs}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.observation(obs), float(reward), terminated, truncated, {**info, "true_obs": obs}

    def observation(self, observation: np.ndarray) -> np.ndarray:
        noise = self.rng.standard_normal(observation.shape) * self.scale
        return (observation + noise).astype(observation.dtype)


def observation_names(env: gym.Env) -> list[str]:
    """Names of the observation entries, read off the MuJoCo model: `qpos:<joint>[:axis]`, `qvel:...`.

    Matches the `*-v5` layout of positions (minus the excluded root coordinates) then velocities.
    """
    unwrapped: Any = env.unwrapped
    model: mujoco.MjModel = unwrapped.model
    qpos, qvel = _joint_coordinate_names(model)
    excluded = unwrapped._exclude_current_positions_from_observation
    skip = {"Ant-v5": 2}.get(env.spec.id if env.spec else "", 1) if excluded else 0
    names = [f"qpos:{n}" for n in qpos[skip:]] + [f"qvel:{n}" for n in qvel]
    dim = env.observation_space.shape[0]
    if len(names) != dim:
        return [f"obs_{i}" for i in range(dim)]
    return names


def action_names(env: gym.Env) -> list[str]:
    """Actuator names, or the name of the joint an unnamed actuator drives."""
    model: mujoco.MjModel = env.unwrapped.model  # type: ignore[attr-defined]
    names = []
    for i in range(model.nu):
        joint = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(model.actuator_trnid[i, 0]))
        names.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or joint or f"actuator_{i}")
    return names


def _joint_coordinate_names(model: mujoco.MjModel) -> tuple[list[str], list[str]]:
    free_pos, free_vel = ("x", "y", "z", "qw", "qx", "qy", "qz"), ("vx", "vy", "vz", "wx", "wy", "wz")
    qpos: list[str] = []
    qvel: list[str] = []
    for j in range(model.njnt):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint_{j}"
        kind = model.jnt_type[j]
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            qpos += [f"{name}:{axis}" for axis in free_pos]
            qvel += [f"{name}:{axis}" for axis in free_vel]
        elif kind == mujoco.mjtJoint.mjJNT_BALL:
            qpos += [f"{name}:{axis}" for axis in ("qw", "qx", "qy", "qz")]
            qvel += [f"{name}:{axis}" for axis in ("wx", "wy", "wz")]
        else:
            qpos.append(name)
            qvel.append(name)
    return qpos, qvel


def episode_seed(seed: int, stream: str, episode: int) -> int:
    """The reset seed of one episode: independent streams per (seed, purpose), stable across runs."""
    return int(np.random.SeedSequence([seed, episode, *stream.encode()]).generate_state(1)[0])
