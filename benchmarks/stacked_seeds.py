"""How much ten seeds trained together cost against one: the policy update of `rail policy`.

One update = a minibatch of 64 per seed, Gaussian NLL of the 5x256 policy, backward, fused Adam step.
Baseline: one seed as an ordinary `nn.Sequential` of `nn.Linear` with fused Adam (the best of 1 and 2 threads).
Stacked: `GaussianPolicy` with N seeds in (N, in, out) weights, one `baddbmm` per layer, per-seed indices;
bfloat16: its matmuls under CPU autocast (`policy.precision`).

    .venv/bin/python benchmarks/stacked_seeds.py [--steps 300]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from torch import nn

from rail.methods.bc import IndexSampler
from rail.methods.losses import weighted_nll
from rail.models.nets import GaussianPolicy, gaussian_log_prob

OBS, ACT, ROWS, BATCH = 11, 3, 200_000, 64


def data() -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(0)
    return (
        torch.as_tensor(rng.normal(size=(ROWS, OBS)), dtype=torch.float32),
        torch.as_tensor(rng.uniform(-1, 1, (ROWS, ACT)), dtype=torch.float32),
    )


def time_steps(step, steps: int) -> float:
    for _ in range(30):
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return (time.perf_counter() - start) / steps


def plain_one_seed(steps: int) -> float:
    obs, act = data()
    layers: list[nn.Module] = []
    for fan_in in [OBS] + [256] * 4:
        layers += [nn.Linear(fan_in, 256), nn.ReLU()]
    net = nn.Sequential(*layers, nn.Linear(256, 2 * ACT))
    optimiser = torch.optim.Adam(net.parameters(), lr=5e-4, fused=True)

    def step() -> None:
        idx = torch.randint(0, ROWS, (BATCH,))
        out = net(obs[idx])
        loss = -gaussian_log_prob(act[idx], out[:, :ACT], out[:, ACT:].clamp(-5, 2)).mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()

    return time_steps(step, steps)


def stacked_step(n: int, first_seed: int = 0, precision: str = "float32") -> Callable[[], None]:
    obs, act = data()
    policy = GaussianPolicy(
        n_models=n,
        obs_dim=OBS,
        act_dim=ACT,
        hidden=[256] * 5,
        seeds=list(range(first_seed, first_seed + n)),
        obs_mean=np.zeros(OBS),
        obs_std=np.ones(OBS),
        log_std_min=-5,
        log_std_max=2,
    )
    optimiser = torch.optim.Adam(policy.parameters(), lr=5e-4, fused=True)
    sample = IndexSampler(n, ROWS, None, torch.Generator().manual_seed(first_seed))

    def step() -> None:
        idx = sample(BATCH)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bfloat16"):
            loss = weighted_nll(-policy.log_prob(obs[idx], act[idx]), None, "sample")
        optimiser.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimiser.step()

    return step


def stacked(n: int, steps: int, precision: str = "float32") -> float:
    return time_steps(stacked_step(n, precision=precision), steps)


def stacked_on_threads(n: int, workers: int, steps: int) -> float:
    """n seeds split into `workers` stacks, each stepped on its own Python thread (torch frees the GIL)."""
    halves = [stacked_step(n // workers, k * (n // workers)) for k in range(workers)]
    with ThreadPoolExecutor(workers) as pool:

        def step() -> None:
            for future in [pool.submit(h) for h in halves]:
                future.result()

        return time_steps(step, steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    rows = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        rows.append(("plain nn.Sequential, 1 seed", threads, 1, plain_one_seed(args.steps)))
        for n in (1, 3, 5, 10):
            rows.append((f"stacked, {n} seeds", threads, n, stacked(n, args.steps)))
        for n in (1, 10):
            rows.append((f"stacked, {n} seeds, bfloat16", threads, n, stacked(n, args.steps, "bfloat16")))
    torch.set_num_threads(1)
    rows.append(("stacked, 2 x 5 seeds on 2 threads", 1, 10, stacked_on_threads(10, 2, args.steps)))
    baseline = min(r[3] for r in rows if r[0].startswith("plain"))
    print(f"{'variant':36s} threads  ms/update  x one seed  seed-updates/s")
    for name, threads, n, t in rows:
        print(f"{name:36s} {threads:7d}  {t * 1e3:9.2f}  {t / baseline:10.2f}  {n / t:14.0f}")
    for suffix in ("", ", bfloat16"):
        best10 = min(r[3] for r in rows if r[0] == f"stacked, 10 seeds{suffix}")
        print(f"10 seeds stacked{suffix}: {best10 / baseline:.2f}x the wall time of one seed (serial: 10x)")


if __name__ == "__main__":
    main()
