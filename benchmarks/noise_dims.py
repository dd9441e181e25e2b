"""Probe (issue 15): which observation dims' noise breaks an env's demonstrator. Its D4RL score with `raw`
noise N(0, σ²) on no dim, on every dim, and on one dim at a time, on the grid's data set of the env
(`rail paper`'s cache, built if missing). The demonstrator acts as it did when it recorded D_E.

    .venv/bin/python benchmarks/noise_dims.py [--env HalfCheetah-v5] [--sigma 0.05] [--episodes 3]

On HalfCheetah the root height (dim 0) alone does what noise on all 17 dims does (docs/kalman.md, "HalfCheetah").
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

from rail.config import load_params
from rail.data.demonstrator import expert_demonstrator
from rail.data.offline import load_offline
from rail.data.rollout import Policy
from rail.envs import d4rl_score, episode_seed, make_env
from rail.grid import tasks
from rail.grid.spec import load_paper, paper_cells


def grid_folder(env_id: str, cache: str) -> Path:
    """The env's main data set of the paper grid (D_S = every tier), prepared in `cache`."""
    cells = paper_cells(load_paper("paper.yaml"), load_params())
    spec = next(c.data for c in cells if c.data.env_id == env_id and c.data.name == "")
    tasks.prepare(spec, cache)
    return Path(cache) / spec.key / env_id


def episode_return(env: gym.Env, policy: Policy, scale: np.ndarray, episode: int) -> float:
    rng = np.random.default_rng(episode_seed(0, "noise-dims/noise", episode))
    obs, _ = env.reset(seed=episode_seed(0, "noise-dims/env", episode))
    total, done, step = 0.0, False, 0
    while not done:
        noisy = obs + scale * rng.standard_normal(obs.shape)
        obs, reward, terminated, truncated, _ = env.step(policy(noisy[None].astype(np.float32), step)[0])
        total, done, step = total + float(reward), terminated or truncated, step + 1
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--sigma", type=float, default=0.05)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--cache", default="data/grid")
    args = parser.parse_args()
    folder = grid_folder(args.env, args.cache)
    policy = expert_demonstrator(load_params().demos, folder, args.env)
    data = load_offline(folder, args.env)
    std = data.obs[data.is_expert].std(0)
    dims = data.obs.shape[1]
    rows = [("none", np.zeros(dims), ""), ("all", np.ones(dims), "")]
    rows += [(f"dim {i}", np.eye(dims)[i], f"{std[i]:.3f}") for i in range(dims)]
    env = make_env(args.env)
    print(f"{args.env}, raw σ = {args.sigma}, {args.episodes} episodes; D4RL score of the demonstrator")
    print("noise on   score  per episode            D_E std of the dim")
    for name, mask, dim_std in rows:
        returns = [episode_return(env, policy, args.sigma * mask, e) for e in range(args.episodes)]
        scores = d4rl_score(args.env, np.array(returns))
        print(f"{name:9} {scores.mean():6.1f}  {np.round(scores, 1)!s:22} {dim_std}", flush=True)
    env.close()


if __name__ == "__main__":
    main()
