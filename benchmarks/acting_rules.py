"""Probe (issue 15): what acting on the filter's posterior changes in a Kalman policy's action, its direction
or its length. A method's policies of one seed block and their filter (ccil-kalman's by default; the paper
grid's, trained from its cached models if this probe's cache lacks them) act on tuning episodes under `raw`
noise by each rule:

- x̂: μ(x̂), ccil-kalman's rule;
- average: the mean of μ over the filter's cubature points, c = 1.5 (ccil-kalman-posterior's rule);
- average's direction at x̂'s length, and x̂'s direction at the average's length;
- x̂ × 0.93: a uniform shrink about as large as the average's mean one.

    .venv/bin/python benchmarks/acting_rules.py [--env Walker2d-v5] [--sigmas 0.1 0.2] [--episodes 10]
        [--method bc-expert --filter simulator] [--rules x̂ average]

On Hopper the average's gain is its length, on Walker2d its loss is too (docs/kalman.md, "What the posterior
average changes"). `--filter simulator` gives the policies ccil-kalman-sim's filter instead of their own (the
env's simulator as the process model, its settings), so a method without a filter (bc-expert) can be probed
too (docs/kalman.md, "The posterior on the simulator's filter"); CCIL's policies on that filter are
`--method ccil-kalman-sim`.
"""

from __future__ import annotations

import argparse
import dataclasses
import unicodedata
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from rail.config import load_params
from rail.envs import ObservationNoise, d4rl_score, episode_seed, make_env
from rail.grid import tasks
from rail.grid.spec import data_spec, dynamics_cell, filter_dynamics_cell, offline_cell
from rail.methods.offline import Fitted, TrainingSet, fit, method_settings, needs_filter_dynamics
from rail.methods.offline.bc_kalman import acting_on
from rail.methods.offline.ccil_kalman_sim import simulator_filter
from rail.models.numpy_nets import NumpyPolicy

SPREAD = 1.5  # c, ccil-kalman-posterior's spread of the cubature points (its Settings)
Rule = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (μ(x̂), the average), both clipped -> action


def _length(a: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a, axis=-1, keepdims=True)


RULES: dict[str, Rule] = {
    "x̂": lambda at_mean, average: at_mean,
    "average": lambda at_mean, average: average,
    "average's direction, x̂'s length": lambda at_mean, average: average * _length(at_mean) / _length(average),
    "x̂'s direction, average's length": lambda at_mean, average: at_mean * _length(average) / _length(at_mean),
    "x̂ × 0.93": lambda at_mean, average: 0.93 * at_mean,
}


def _padded(text: str, width: int) -> str:
    """`text` padded to `width` columns on screen (a combining mark, as in x̂, takes none)."""
    return text + " " * (width - sum(not unicodedata.combining(c) for c in text))


def fitted_policies(
    method: str, env_id: str, seeds: tuple[int, ...], cache: str
) -> tuple[Fitted, TrainingSet]:
    """`method` fitted on the grid's data set and models of `seeds` (kept in `cache/probe/`), and that set."""
    params = load_params()
    data = data_spec(params, env_id)
    cell = offline_cell(params, data, method, seeds)
    prepared = tasks.timed(str(Path.cwd()), 1, tasks.prepare, data, cache)
    base = prepared.value.carry
    path = Path(cache) / "probe" / f"{cell.key}.pt"
    if path.exists():  # this probe's own file, written below
        return torch.load(path, weights_only=False), TrainingSet(base.data, base.density)
    upstream = [dynamics_cell(params, data, method, seeds), filter_dynamics_cell(params, data, method, seeds)]
    models = [None if c is None else tasks.cached(cache, "dynamics", c, prepared).carry for c in upstream]
    train = TrainingSet(base.data, base.density, {}, *models)
    options = tasks._options(cell)
    fitted = fit(method, train, tasks._group("policy", cell), seeds=list(seeds), options=options, desc=method)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(fitted, path)
    return fitted, train


def on_simulator_filter(fitted: Fitted, train: TrainingSet) -> Fitted:
    """`fitted`'s policies acting on ccil-kalman-sim's filter (its settings from params.yaml)."""
    options = method_settings("ccil-kalman-sim", load_params().methods)
    return acting_on(fitted, simulator_filter(train, options, fitted.policy.n_seeds), {})


def rollouts(
    fitted: Fitted, env_id: str, rule: Rule, sigma: float, episodes: int, spread: float = SPREAD
) -> dict[str, np.ndarray]:
    """Scores, lengths, falls and mean |action| (seeds, episodes) of the policies acting by `rule`."""
    mu = NumpyPolicy(fitted.policy)
    estimator = dataclasses.replace(fitted.estimator, posterior_spread=spread, posterior_pairs=0).start()
    n = fitted.policy.n_seeds
    envs = [
        [ObservationNoise(make_env(env_id), sigma=sigma, space="raw") for _ in range(episodes)]
        for _ in range(n)
    ]
    low, high = envs[0][0].action_space.low, envs[0][0].action_space.high
    obs = np.zeros((n, episodes, envs[0][0].observation_space.shape[0]))
    for k in range(n):
        for e in range(episodes):
            obs[k, e], _ = envs[k][e].reset(seed=episode_seed(8919, "evaluate", e))  # the tuning episodes
    returns, steps, size, fell = (np.zeros((n, episodes)) for _ in range(4))
    alive = np.ones((n, episodes), dtype=bool)
    points = estimator.reset(obs)
    while alive.any():
        b, m, d = points.shape[1:]  # episodes, points per episode, state dims
        average = mu(points.reshape(n, b * m, d)).reshape(n, b, m, -1).mean(2)
        at_mean = mu(points.mean(2))  # the cubature points are symmetric about x̂
        actions = np.clip(rule(np.clip(at_mean, low, high), np.clip(average, low, high)), low, high)
        for i, e in zip(*np.nonzero(alive), strict=True):
            obs[i, e], reward, terminated, truncated, _ = envs[i][e].step(actions[i, e])
            returns[i, e] += reward
            steps[i, e] += 1
            size[i, e] += np.abs(actions[i, e]).mean()
            fell[i, e], alive[i, e] = terminated, not (terminated or truncated)
        points = estimator.step(actions, obs, alive)
    return {"scores": d4rl_score(env_id, returns), "steps": steps, "fell": fell, "size": size / steps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Walker2d-v5")
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.1, 0.2])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--cache", default="data/grid")
    parser.add_argument("--method", default="ccil-kalman", help="whose policies (and filter) act")
    parser.add_argument("--filter", choices=["own", "simulator"], default="own")
    parser.add_argument("--rules", nargs="+", choices=list(RULES), default=list(RULES))
    parser.add_argument("--spread", type=float, default=SPREAD, help="c, the cubature points' spread")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.filter == "simulator" and needs_filter_dynamics(
        args.method, method_settings(args.method, load_params().methods)
    ):  # its own filter's process model would be trained only to be replaced
        parser.error(
            f"{args.method} learns a filter of its own: probe its -sim variant (e.g. ccil-kalman-sim)"
        )
    fitted, train = fitted_policies(args.method, args.env, tuple(args.seeds), args.cache)
    if args.filter == "simulator":
        fitted = on_simulator_filter(fitted, train)
    elif fitted.estimator is None:
        parser.error(
            f"{args.method}'s policies act on the observation: give them a filter (--filter simulator)"
        )
    print(
        f"{args.env}, {args.method}'s policies of seeds {args.seeds} on the {args.filter} filter, raw noise, "
        f"{args.episodes} tuning episodes each, c = {args.spread}"
    )
    print(
        "σ     rule                                score  per seed                        steps  falls  |a|"
    )
    for sigma in args.sigmas:
        for name in args.rules:
            run = rollouts(fitted, args.env, RULES[name], sigma, args.episodes, args.spread)
            per_seed = np.round(run["scores"].mean(1), 1)
            print(
                f"{sigma:<5} {_padded(name, 34)} {run['scores'].mean():6.1f}  {per_seed!s:30} {run['steps'].mean():6.0f}"
                f"  {run['fell'].mean():5.2f}  {run['size'].mean():.3f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
