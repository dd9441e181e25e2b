"""Probe (issue 15): which observation dims a cloned policy needs, and whose `raw` noise breaks it. BC on the
grid's D_E (params.yaml `policy`, seeds stacked) is scored on the protocol's episodes with N(0, σ²) on no dim, on
each group of dims (the root's and the joints' positions and velocities) and on every dim; then a clone trained
and acting with the `--hide` dims held at D_E's mean is scored at σ = 0 and with the noise on every other dim.

    .venv/bin/python benchmarks/needed_dims.py --env Ant-v5 --hide 0-4 [--sigma 0.2] [--seeds 3]

On Ant the root's height and orientation take most of the damage and the gait does not need them; Hopper's
balance needs its root height and angle (docs/kalman.md, "Why the history policy holds on Ant").
"""

from __future__ import annotations

import argparse

import numpy as np
from noise_dims import grid_folder

from rail.config import load_params
from rail.data.offline import load_offline
from rail.envs import d4rl_score, make_env, observation_names
from rail.evaluation import evaluate_policy
from rail.methods.bc import train_bc
from rail.methods.offline._clone import bc_settings
from rail.models.nets import GaussianPolicy


class Held:
    """An estimator that passes the observation on with some dims replaced by constants."""

    def __init__(self, dims: list[int], values: np.ndarray) -> None:
        self.dims, self.values = dims, values

    def start(self) -> Held:
        return self

    def reset(self, obs: np.ndarray) -> np.ndarray:
        return self._held(obs)

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        return self._held(obs)

    def _held(self, obs: np.ndarray) -> np.ndarray:
        out = obs.copy()
        out[..., self.dims] = self.values
        return out


def dim_groups(names: list[str]) -> dict[str, list[int]]:
    groups = {
        "root positions": lambda n: n.startswith("qpos:root"),
        "joint positions": lambda n: n.startswith("qpos:") and not n.startswith("qpos:root"),
        "root velocities": lambda n: n.startswith("qvel:root"),
        "joint velocities": lambda n: n.startswith("qvel:") and not n.startswith("qvel:root"),
    }
    return {g: [i for i, n in enumerate(names) if test(n)] for g, test in groups.items()}


def clone(obs: np.ndarray, action: np.ndarray, seeds: list[int], hide: list[int]) -> GaussianPolicy:
    cfg = load_params().policy
    std = obs.std(0)
    std[hide] = 1.0  # a held dim is constant
    policy = GaussianPolicy(
        n_models=len(seeds),
        obs_dim=obs.shape[1],
        act_dim=action.shape[1],
        hidden=cfg.hidden,
        seeds=seeds,
        obs_mean=obs.mean(0),
        obs_std=std,
        log_std_min=cfg.log_std_min,
        log_std_max=cfg.log_std_max,
    )
    train_bc(policy, obs, action, weights=None, settings=bc_settings(cfg), seed=seeds[0], desc="BC")
    return policy


def parse_dims(text: str) -> list[int]:
    dims: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        dims += list(range(int(low), int(high or low) + 1))
    return dims


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Ant-v5")
    parser.add_argument("--hide", type=parse_dims, default=parse_dims("0-4"), help="dims, e.g. 0-4 or 0,1")
    parser.add_argument("--sigma", type=float, default=0.2)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--cache", default="data/grid")
    args = parser.parse_args()
    evaluate = load_params().evaluate
    data = load_offline(grid_folder(args.env, args.cache), args.env)
    obs, action = data.obs[data.is_expert], data.action[data.is_expert]
    dims, seeds = obs.shape[1], list(range(args.seeds))
    names = observation_names(make_env(args.env))

    def score(policy: GaussianPolicy, noisy: list[int], sigma: float, held: Held | None = None) -> str:
        mask = np.zeros(dims)
        mask[noisy] = (
            1.0  # `std` noise scaled by a 0/1 mask: raw N(0, σ²) on these dims, the protocol's draws
        )
        returns = evaluate_policy(
            policy,
            args.env,
            sigma=sigma,
            space="std",
            obs_std=mask,
            episodes=evaluate.episodes,
            seed=evaluate.seed,
            estimator=held,
        )
        per_seed = d4rl_score(args.env, returns).mean(1)
        return f"{per_seed.mean():6.1f}  {np.round(per_seed, 1)}"

    print(
        f"{args.env}, D_E {len(obs)} rows, BC seeds {seeds}, {evaluate.episodes} protocol episodes per seed"
    )
    full = clone(obs, action, seeds, [])
    print(f"  every dim seen, no noise: {score(full, [], 0.0)}", flush=True)
    for group, members in [*dim_groups(names).items(), ("every dim", list(range(dims)))]:
        spread = obs[:, members].std(0)
        label = f"raw σ = {args.sigma} on {group} (D_E std {spread.min():.2f}-{spread.max():.2f})"
        print(f"  {label}: {score(full, members, args.sigma)}", flush=True)
    held_dims = ", ".join(names[i] for i in args.hide)
    held = Held(args.hide, obs[:, args.hide].mean(0))
    blind = obs.copy()
    blind[:, args.hide] = held.values
    hidden = clone(blind, action, seeds, args.hide)
    rest = [i for i in range(dims) if i not in args.hide]
    print(f"  {held_dims} held at D_E's mean, in training and acting:", flush=True)
    for sigma in (0.0, args.sigma / 2, args.sigma):
        print(f"    raw σ = {sigma} on every other dim: {score(hidden, rest, sigma, held)}", flush=True)


if __name__ == "__main__":
    main()
