"""The Kalman estimator's cost per step (issue 15), against the env's own step.

    .venv/bin/python benchmarks/kalman_step.py [--env Hopper-v5] [--steps 2000] [--process simulator]
        [--posterior-spread 1.5] [--posterior-pairs 1] [--members 5] [--history 8]

Times KalmanEstimator.step with bc-kalman's process model (3×256, untrained weights: the cost does not depend
on them), or with ccil-kalman-sim's (the env's simulator, a forward-difference Jacobian), for one episode (the
online loop's case) and for a batch of 10 seeds × 10 episodes (the evaluation's), beside `env.step` of the same
env. With --posterior-spread, also the filter and the policy's action together (params.yaml's policy,
untrained), acting on x̂, on the posterior's cubature points (`*-posterior` methods: 2d policy evaluations and
one d × d eigendecomposition more per step) and on m drawn antithetic pairs (`ccil-kalman-posterior-pair`: 2m
evaluations and the same eigendecomposition); for one episode through the online run's compiled per-step path.
--members M makes every seed's policy an ensemble of M (`ccil-kalman-ensemble`, `-ensemble-posterior`).
With --history K, also a history policy's step (`bc-history`: its window shifted and the policy on K
observations and K − 1 actions) against the same policy on one observation, with no filter. Prints µs per
step and the ratio; one thread, as the grid's workers run.
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from rail.config import load_params
from rail.envs import make_env
from rail.evaluation import actions_on
from rail.methods.offline.bc_kalman import Settings
from rail.models.dynamics import DynamicsModel
from rail.models.history import HistorySpec
from rail.models.kalman import (
    KalmanEstimator,
    LearnedProcess,
    PosteriorPairs,
    PosteriorPoints,
    SimulatorProcess,
    Structure,
    kinematic_pairs,
)
from rail.models.nets import GaussianPolicy
from rail.models.numpy_nets import NumpyPolicy
from rail.online.run import choose_action


def structure_for(env, n_models: int) -> Structure:
    pos, vel = kinematic_pairs(env)
    d = env.observation_space.shape[0]
    learned = np.setdiff1d(np.arange(d), pos)
    return Structure(
        dt=float(env.unwrapped.dt),
        pos=pos,
        vel=vel,
        learned=learned,
        q_kin=np.full(len(pos), 1e-8),
        q_kin_clipped=np.full(len(pos), 1e-4),
        v_clip=np.full(len(pos), np.inf),
        q_learned=np.full((n_models, len(learned)), 1e-3),
        prior_mean=np.zeros(d),
        prior_var=np.full(d, 1e-4),
    )


def per_step(fn, steps: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - start) / steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--process", choices=["learned", "simulator"], default="learned")
    parser.add_argument("--posterior-spread", type=float, default=0.0, help="also time acting on the points")
    parser.add_argument("--posterior-pairs", type=int, default=1, help="drawn pairs per step, with a spread")
    parser.add_argument(
        "--members", type=int, default=1, help="policies per seed (an ensemble's mean action)"
    )
    parser.add_argument("--history", type=int, default=0, help="also time a history policy on K observations")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = make_env(args.env)
    start_obs, _ = env.reset(seed=0)
    d, act = env.observation_space.shape[0], env.action_space.shape[0]
    action = np.zeros(act)

    def env_step() -> None:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()

    env_us = per_step(env_step, args.steps)
    print(f"{args.env} env.step: {env_us:.0f} µs")
    hidden = Settings().dynamics.hidden
    for n, b in ((1, 1), (10, 10)):
        structure = structure_for(env, n)
        if args.process == "simulator":
            process = SimulatorProcess(args.env, structure.learned, n)
        else:
            model = DynamicsModel(n_models=n, obs_dim=d, act_dim=act, hidden=hidden, seeds=list(range(n)))
            process = LearnedProcess(model, structure.learned)
        if args.history:
            time_history(HistorySpec(args.history, act), n, b, d, env_us, args.steps)
        kf = KalmanEstimator(structure, process)
        rng = np.random.default_rng(0)
        obs = rng.normal(size=(n, b, d))
        if args.process == "simulator":
            obs = start_obs + 0.01 * obs  # a state the simulator can step from
        kf.reset(obs)
        acts = np.zeros((n, b, act))
        us = per_step(functools.partial(kf.step, acts, obs), max(args.steps // (n * b), 50))
        print(
            f"filter, {n} seed(s) × {b} episode(s): {us:.0f} µs per step, {us / (n * b):.0f} µs per episode-step "
            f"= {us / (n * b) / env_us:.2f}× env.step"
        )
        if args.posterior_spread > 0:
            act_on = policy_actor(n, b, d, act, args.members)
            rules = (
                ("x̂", kf),
                ("the posterior's cubature points", PosteriorPoints(kf, args.posterior_spread)),
                (
                    f"{args.posterior_pairs} drawn pair(s)",
                    PosteriorPairs(kf, args.posterior_spread, args.posterior_pairs),
                ),
            )
            for name, filtering in rules:
                step = functools.partial(acting_step, act_on, filtering, acts, obs)
                us = per_step(step, max(args.steps // (n * b), 50))
                print(
                    f"  filter + policy on {name}: {us / (n * b):.0f} µs per episode-step "
                    f"= {us / (n * b) / env_us:.2f}× env.step"
                )


def time_history(spec: HistorySpec, n: int, b: int, d: int, env_us: float, steps: int) -> None:
    """A history policy's step (the window shifted, the policy on it) beside the policy on the observation."""
    obs, acts = np.zeros((n, b, d)), np.zeros((n, b, spec.past_actions))
    for name, windowed in (("one observation", False), (f"{spec.window} observations", True)):
        act_on = policy_actor(n, b, spec.input_dim(d) if windowed else d, spec.past_actions)
        step = functools.partial(act_on, obs)
        if windowed:
            history = spec.start()
            history.reset(obs)
            step = functools.partial(acting_step, act_on, history, acts, obs)
        us = per_step(step, max(steps // (n * b), 50)) / (n * b)
        print(f"  policy on {name} ({n} × {b}): {us:.0f} µs per episode-step = {us / env_us:.2f}× env.step")


def acting_step(act_on, filtering, actions: np.ndarray, obs: np.ndarray) -> np.ndarray:
    return act_on(filtering.step(actions, obs))


def policy_actor(n: int, b: int, d: int, act: int, members: int = 1):
    """act(seen) of params.yaml's policy (untrained, n seeds of `members` each): for one episode, the online
    run's compiled per-step path (`choose_action`, μ or the points' mean μ); for a batch or an ensemble (which
    that path does not serve), the evaluation's."""
    cfg = load_params().policy
    policy = GaussianPolicy(
        n_models=n, obs_dim=d, act_dim=act, hidden=cfg.hidden, seeds=list(range(n)), obs_mean=np.zeros(d),
        obs_std=np.ones(d), log_std_min=cfg.log_std_min, log_std_max=cfg.log_std_max, members=members,
    )  # fmt: skip
    actor, rng, unbounded = NumpyPolicy(policy), np.random.default_rng(0), np.full(act, np.inf)
    if n * b == 1 and members == 1:
        return lambda seen: choose_action(actor, seen[0, 0], rng, 0.0, -unbounded, unbounded)
    return lambda seen: actions_on(lambda x, t: actor(x), seen, 0)


if __name__ == "__main__":
    with threadpool_limits(1):  # BLAS threads fighting over busy cores made the filter up to 50× slower
        main()
