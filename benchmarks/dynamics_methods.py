"""The cost of CCIL and Stable BC per update, 5 stacked seeds: the dynamics model's step under each Lipschitz
control, CCIL's labelling and BC step, Stable BC's step (NLL + closed-loop Jacobian + eigenvalues).

With a demos folder, the dynamics rows are its D_E (and every tier's transitions are checked for episode
crossings first); without, random data of the env's dims.

    .venv/bin/python benchmarks/dynamics_methods.py [--demos data/demos/Hopper-v5] [--steps 200]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from rail.config import PolicyConfig
from rail.data.offline import load_offline
from rail.methods.bc import BCSettings, train_bc
from rail.methods.offline.ccil import CCIL_LABELS, corrective_labels
from rail.methods.offline.stable_bc import closed_loop_jacobian, eigen_penalty
from rail.models.dynamics import CCIL_DYNAMICS, DynamicsModel, _Trainer, check_transitions, normalisation
from rail.models.nets import GaussianPolicy

SEEDS = [0, 1, 2, 3, 4]
DIMS = {"Hopper-v5": (11, 3), "Walker2d-v5": (17, 6), "HalfCheetah-v5": (17, 6), "Ant-v5": (27, 8)}


def per_call(fn: Callable[[], object], steps: int, warm: int = 5) -> float:
    for _ in range(warm):
        fn()
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - start) / steps * 1e3


def random_rows(obs_dim: int, act_dim: int, rows: int = 8000) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(0)
    s = rng.normal(size=(rows, obs_dim)).astype(np.float32)
    a = rng.uniform(-1, 1, (rows, act_dim)).astype(np.float32)
    return s, a, (s + 0.01 * rng.normal(size=s.shape)).astype(np.float32)


def policy_for(s: np.ndarray, act_dim: int) -> GaussianPolicy:
    return GaussianPolicy(
        n_models=len(SEEDS),
        obs_dim=s.shape[1],
        act_dim=act_dim,
        hidden=[256] * 5,
        seeds=SEEDS,
        obs_mean=s.mean(0),
        obs_std=s.std(0) + 1e-3,
        log_std_min=-5,
        log_std_max=2,
    )


def bench_env(env_id: str, rows: tuple[np.ndarray, ...], steps: int, all_kinds: bool) -> None:
    s, a, sp = rows
    settings = CCIL_DYNAMICS[env_id]
    model = DynamicsModel(
        n_models=len(SEEDS),
        obs_dim=s.shape[1],
        act_dim=a.shape[1],
        hidden=settings.hidden,
        seeds=SEEDS,
        **normalisation(s, a, sp),
    )
    s_t, a_t, y = (
        torch.as_tensor(s),
        torch.as_tensor(a),
        model.target(torch.as_tensor(s), torch.as_tensor(sp)),
    )
    batch = min(settings.batch_size, len(s))
    per_epoch = len(s) // batch
    kinds = (
        ("none", "soft_sampling", "spectral_normalization", "slack") if all_kinds else (settings.lipschitz,)
    )
    for kind in kinds:
        trainer = _Trainer(model, dataclasses.replace(settings, lipschitz=kind), SEEDS, "bench")
        idx = torch.randint(0, len(s), (len(SEEDS), batch))
        ms = per_call(lambda t=trainer, i=idx: t.step(s_t[i], a_t[i], y[i]), max(20, steps // 4), warm=10)
        mark = " (CCIL's)" if kind == settings.lipschitz else ""
        print(
            f"{env_id} dynamics {kind}{mark}: {ms:.1f} ms/step (batch {batch}, hidden {settings.hidden}); "
            f"{settings.epochs} epochs x {per_epoch} steps = {settings.epochs * per_epoch * ms / 1e3:.0f} s"
        )
    start = time.perf_counter()
    labels = corrective_labels(model, s, a, sp, CCIL_LABELS[env_id], SEEDS)
    print(
        f"{env_id} labels ({CCIL_LABELS[env_id].kind}): {labels.keep.size} in {time.perf_counter() - start:.2f} s"
    )

    policy = policy_for(s, a.shape[1])
    cfg = PolicyConfig()
    bc = BCSettings(steps=steps, batch_size=cfg.batch_size, lr=cfg.lr, weighting="sample", log_every=steps)
    weights = np.ones((len(SEEDS), len(s) * 2))
    obs2, act2 = np.concatenate([s, s]), np.concatenate([a, a])
    start = time.perf_counter()
    train_bc(policy, obs2, act2, weights=weights, settings=bc, seed=0, desc="bench")
    bc_ms = (time.perf_counter() - start) / steps * 1e3
    print(f"{env_id} CCIL BC step (sampled rows): {bc_ms:.1f} ms; 30k steps = {30 * bc_ms:.0f} s")

    model.requires_grad_(False)
    optimiser = torch.optim.Adam(policy.parameters(), lr=cfg.lr, fused=True)

    def stable_step() -> None:
        i = torch.randint(0, len(s), (len(SEEDS), cfg.batch_size))
        obs = s_t[i]
        nll = -policy.log_prob(obs, a_t[i]).mean(-1)
        loss = nll + eigen_penalty(closed_loop_jacobian(model, policy, obs) / 0.008, 1e-4, "bench").sum(-1)
        optimiser.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimiser.step()

    ms = per_call(stable_step, steps)
    print(f"{env_id} Stable BC step: {ms:.1f} ms; 30k steps = {30 * ms / 60:.0f} min")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, default=None, help="a demos folder (e.g. data/demos/Hopper-v5)")
    parser.add_argument("--envs", nargs="*", default=["Hopper-v5"])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--all-kinds", action="store_true", help="every Lipschitz control, not only CCIL's")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for env_id in args.envs:
        if args.demos is not None:
            data = load_offline(args.demos, env_id)
            for tier in range(len(data.tiers)):
                check_transitions(data, np.flatnonzero(data.tier == tier), "bench")
            print(f"{env_id}: every tier's {len(data)} transitions pass check_transitions")
            train = data.is_expert
            rows: tuple[np.ndarray, ...] = (data.obs[train], data.action[train], data.next_obs[train])
            rows = tuple(x[: int(0.8 * len(x))] for x in rows)  # the hold-out's share left out
        else:
            rows = random_rows(*DIMS[env_id])
        bench_env(env_id, rows, args.steps, args.all_kinds)


if __name__ == "__main__":
    main()
