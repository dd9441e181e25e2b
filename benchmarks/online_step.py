"""Per-step cost of an online run, in µs: env.step, policy (μ, σ and the sampled action), d(s, a), κ, MCAP, rerun,
and each online method's `observe` (what its learner does with a step; its updates are not counted).

    .venv/bin/python benchmarks/online_step.py [--env Hopper-v5] [--steps 5000]

Uses the pipeline's density model and offline RAIL policy (run `make run` first). Each part is timed over the
same recorded steps; MCAP and rerun write to a temporary folder. Updates are excluded (they are reported by
`rail online` and `rail audit` separately).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from rail.config import Params, load_params
from rail.methods.online import Transition
from rail.models.numpy_nets import NumpyDiscriminator, NumpyPolicy
from rail.online.run import COLUMNS, choose_action, score_actions, step_record
from rail.stages.online import Run, prepare
from rail.telemetry.mcap_log import McapRunWriter
from rail.telemetry.rerun_log import RerunRunWriter
from rail.telemetry.robot import RobotModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--sigma", type=float, default=0.1)
    args = parser.parse_args()
    params = load_params()
    spec, metadata = prepare(params, Run(args.env, "frozen", args.sigma, params.seeds[0], 0.4, 1))
    actor, critic = NumpyPolicy(spec.policy), NumpyDiscriminator(spec.disc)
    env, rng = spec.env, np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    timings = {k: 0.0 for k in ("env.step", "policy", "d(s, a)", "κ", "MCAP", "rerun")}
    records, seen = [], []
    obs, info = env.reset(seed=0)
    t0 = time.perf_counter()
    choose_action(actor, obs, np.random.default_rng(), 1.0, low, high)  # compiles, or loads the cache
    spec.scorer(obs)
    print(f"compiled kernels ready in {time.perf_counter() - t0:.2f} s (once per process)")
    true_obs, dt = info["true_obs"], float(env.unwrapped.dt)  # type: ignore[attr-defined]
    clock = time.perf_counter
    for t in range(args.steps):
        t0 = clock()
        action = choose_action(actor, obs, rng, 1.0, low, high)
        t1 = clock()
        t2 = clock()
        kappa, p_e, p_s = spec.scorer(obs)
        t3 = clock()
        counted, shifted, triggered = spec.utm.step(kappa)
        qpos = env.unwrapped.data.qpos.copy()  # type: ignore[attr-defined]
        next_obs, reward, terminated, truncated, info = env.step(action)
        t4 = clock()
        timings["policy"] += t1 - t0
        timings["d(s, a)"] += t2 - t1
        timings["κ"] += t3 - t2
        timings["env.step"] += t4 - t3
        scores = (kappa, p_e, p_s)
        record = step_record(0, t, t, dt, true_obs, obs, obs, qpos, action, reward, scores)
        records.append(record | {"shifted": shifted, "shift_count": spec.utm.count})
        seen.append(
            Transition(
                obs=obs,
                sampled_action=action,
                action=action,
                kappa=kappa,
                shifted=shifted,
                counted=counted,
                triggered=triggered,
                reward=reward,
                next_obs=next_obs,
                terminated=terminated,
                truncated=truncated,
            )
        )
        obs, true_obs = next_obs, info["true_obs"]
        if terminated or truncated:
            obs, info = env.reset(seed=t)
            true_obs = info["true_obs"]
    t0 = clock()
    for start in range(0, len(records), 1000):  # d is scored in blocks (between updates; here 1000 steps)
        score_actions(critic, records[start : start + 1000])
    timings["d(s, a)"] = clock() - t0
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    nq = env.unwrapped.model.nq  # type: ignore[attr-defined]
    with tempfile.TemporaryDirectory() as tmp:
        with (Path(tmp) / "run.mcap").open("wb") as fh:
            writer = McapRunWriter(fh, metadata, obs_dim=obs_dim, act_dim=act_dim, nq=nq, start_ns=0)
            t0 = clock()
            for i, r in enumerate(records):
                writer.write("/rail/step", r, i * 8_000_000)
            writer.close()
            timings["MCAP"] = clock() - t0
        rerun = RerunRunWriter(
            Path(tmp) / "run.rrd",
            RobotModel(env.unwrapped.model),  # type: ignore[attr-defined]
            threshold=0.4,
            recording_id="bench",
        )
        columns = {k: np.asarray([r[k] for r in records]) for k in COLUMNS}
        t0 = clock()
        for start in range(0, len(records), 1000):  # one block per 1000-step episode
            rerun.log_episode(0, {k: v[start : start + 1000] for k, v in columns.items()}, [])
        rerun.close()
        timings["rerun"] = clock() - t0
    per_step = {k: 1e6 * v / args.steps for k, v in timings.items()}
    observe = {m: 1e6 * t / args.steps for m, t in observe_seconds(params, args, seen).items()}
    overhead = sum(v for k, v in per_step.items() if k != "env.step")
    print(f"{args.env}, {args.steps} steps, µs per step:")
    for k, v in per_step.items():
        print(f"  {k:10s} {v:7.1f}")
    for m, v in observe.items():
        total = overhead + v
        print(
            f"  observe ({m}) {v:.1f}: overhead {total:.1f} µs = {total / per_step['env.step']:.2f}× env.step"
        )
    print(
        f"  overhead (all but env.step, no learner) {overhead:.1f} µs = "
        f"{overhead / per_step['env.step']:.2f}× env.step (goal ≤ 0.5× with each method's observe)"
    )


def observe_seconds(params: Params, args: argparse.Namespace, seen: list[Transition]) -> dict[str, float]:
    """Seconds each online method's learner spends in `observe` over the recorded steps; the updates it asks
    for run untimed (a learner may not take more steps before its update, e.g. GAIL's full rollout)."""
    out = {}
    for method in params.online.methods:
        spec, _ = prepare(params, Run(args.env, method, args.sigma, params.seeds[0], 0.4, 1))
        if spec.learner is None:
            continue
        seconds = 0.0
        for step in seen:
            t0 = time.perf_counter()
            wants_update = spec.learner.observe(step)
            seconds += time.perf_counter() - t0
            if wants_update:
                spec.learner.update()
        out[method] = seconds
    return out


if __name__ == "__main__":
    main()
