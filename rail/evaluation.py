"""Evaluating stacked policies in the noisy env: every seed plays the same seeded episodes, acting with μ(s).
A demonstrator (a batch `Policy` of rail.data) plays the same episodes as one seed."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from tqdm import tqdm

from rail.config import EvaluateConfig
from rail.data.rollout import Policy
from rail.envs import NoiseSpace, ObservationNoise, d4rl_score, episode_seed, make_env
from rail.models.nets import GaussianPolicy
from rail.models.numpy_nets import NumpyPolicy


class Estimator(Protocol):
    """What a policy acts on instead of the noisy observation, batched over (seeds, episodes): an input
    (N, B, d′) per episode (a state, or a history policy's window), or K equally weighted states (N, B, K, d)
    whose actions are averaged."""

    def reset(self, obs: np.ndarray) -> np.ndarray: ...

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class EstimatorSpec(Protocol):
    def start(self) -> Estimator: ...


def evaluate_policy(
    policy: GaussianPolicy | Policy,
    env_id: str,
    *,
    sigma: float,
    space: NoiseSpace,
    obs_std: np.ndarray,
    episodes: int,
    seed: int,
    desc: str = "",
    estimator: EstimatorSpec | None = None,
) -> np.ndarray:
    """Episode returns (N seeds, episodes). Episode e starts from the same state and sees the same noise draws
    for every seed, method and σ (common random numbers), so differences come from the policies. With an
    `estimator`, the policies act on its estimate from the noisy observations and their own actions."""
    act, n = _actor(policy)
    envs = [
        [
            ObservationNoise(make_env(env_id), sigma=sigma, space=space, obs_std=obs_std)
            for _ in range(episodes)
        ]
        for _ in range(n)
    ]
    low, high = envs[0][0].action_space.low, envs[0][0].action_space.high
    obs = np.zeros((n, episodes, len(obs_std)), dtype=np.float64)
    for k in range(n):
        for e in range(episodes):
            obs[k, e], _ = envs[k][e].reset(seed=episode_seed(seed, "evaluate", e))
    returns = np.zeros((n, episodes))
    alive = np.ones((n, episodes), dtype=bool)
    filtering = estimator.start() if estimator is not None else None
    seen = filtering.reset(obs) if filtering is not None else obs
    t = 0
    bar = tqdm(total=n * episodes, desc=desc, unit="ep", leave=False, mininterval=2.0)
    with bar, torch.random.fork_rng(devices=[]):  # a demonstrator samples with torch: seeded, kept local
        torch.manual_seed(episode_seed(seed, "evaluate/actions", 0))
        while alive.any():
            actions = np.clip(actions_on(act, seen, t), low, high)
            for k, e in zip(*np.nonzero(alive), strict=True):
                obs[k, e], reward, terminated, truncated, _ = envs[k][e].step(actions[k, e])
                returns[k, e] += reward
                if terminated or truncated:
                    alive[k, e] = False
                    bar.update(1)
            if filtering is not None:
                seen = filtering.step(actions, obs, alive)
            t += 1
    return returns


def actions_on(act: Callable[[np.ndarray, int], np.ndarray], seen: np.ndarray, t: int) -> np.ndarray:
    """Actions on states (N, B, d), or the mean action over each episode's points (N, B, K, d)."""
    if seen.ndim == 3:
        return act(seen, t)
    n, b, k, d = seen.shape
    return act(seen.reshape(n, b * k, d), t).reshape(n, b, k, -1).mean(2)


def _actor(policy: GaussianPolicy | Policy) -> tuple[Callable[[np.ndarray, int], np.ndarray], int]:
    """(act(observations (seeds, episodes, obs), step) -> actions, seeds); a demonstrator is one seed."""
    if isinstance(policy, GaussianPolicy):
        mean_action = NumpyPolicy(policy)
        return lambda obs, t: mean_action(obs), policy.n_seeds

    def act(obs: np.ndarray, t: int) -> np.ndarray:
        flat = obs.reshape(-1, obs.shape[-1])
        return policy(flat, np.full(len(flat), t)).reshape(*obs.shape[:-1], -1)

    return act, 1


def evaluate_protocol(
    policy: GaussianPolicy | Policy,
    env_id: str,
    cfg: EvaluateConfig,
    obs_std: np.ndarray,
    desc: str = "",
    estimator: EstimatorSpec | None = None,
) -> dict[str, dict[str, dict[str, list]]]:
    """Returns and D4RL scores (seeds × episodes) of every noise space × σ of the protocol:
    {space: {"sigma=σ": {"returns": ..., "scores": ...}}}."""
    results: dict[str, dict[str, dict[str, list]]] = {}
    for space in cfg.noise_spaces:
        results[space] = {}
        for sigma in cfg.sigmas:
            returns = evaluate_policy(
                policy,
                env_id,
                sigma=sigma,
                space=space,  # type: ignore[arg-type]
                obs_std=obs_std,
                episodes=cfg.episodes,
                seed=cfg.seed,
                desc=f"{desc} {space} σ={sigma}",
                estimator=estimator,
            )
            results[space][f"sigma={sigma}"] = {
                "returns": returns.round(3).tolist(),
                "scores": np.round(d4rl_score(env_id, returns), 3).tolist(),
            }
    return results
