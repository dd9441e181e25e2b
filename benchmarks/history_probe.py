"""Probe (issue 15, "estimator vs history policy"): does a policy that takes a window of noisy observations and
its past actions, cloned from D_E with raw noise of a random σ, hold up under `raw` noise?

    .venv/bin/python benchmarks/history_probe.py [--env Hopper-v5] [--window 8] [--sigma-max 0.25]

Every training window is the K last observations of a D_E row (repeating the episode's first before its
start) and the K − 1 actions between them (0 before the start), each observation plus N(0, s²) in raw units
with s ~ U[0, sigma_max] drawn per window (`--clean` of them left clean), so the policy is never told the
test σ. Noise is drawn afresh for every minibatch. The policy is the project's 5×256 Gaussian policy (seeds
stacked) on the flattened window, z-scored by D_O's statistics; it trains with BC's NLL, steps, batch and lr
of params.yaml `policy`. It then plays the evaluation's env and noise (`rail.evaluation.evaluate_policy`, μ,
`raw`) on tuning episodes of evaluation seed 8919, not the protocol's. Reads `make run`'s
`data/demos/ENV` and `data/density/ENV` (`dvc repro density@ENV`).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import torch
from denoise_probe import window_rows as denoise_window_rows  # a sibling script of benchmarks/

from rail.config import PolicyConfig, load_params
from rail.data.offline import load_offline
from rail.envs import d4rl_score
from rail.evaluation import evaluate_policy
from rail.methods.density import DensityModel
from rail.models.nets import GaussianPolicy
from rail.paths import demos_dir, density_dir

TUNING_SEED = 8919  # the probes' evaluation seed (docs/kalman.md), not the protocol's


def window_rows(episode: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """`denoise_probe.window_rows`'s windows, the actions from before an episode's start marked −1."""
    idx, aidx = denoise_window_rows(episode, episode, episode, k)
    return idx, np.where(aidx >= idx[:, :1], aidx, -1)


@dataclass
class History:
    """The evaluation's estimator protocol for a history policy: the window of raw observations and past
    actions per (seed, episode), flattened as the policy was trained on it (`act_dim` 0: no actions)."""

    k: int
    act_dim: int

    def start(self) -> History:
        return History(self.k, self.act_dim)

    def reset(self, obs: np.ndarray) -> np.ndarray:
        self.obs = np.repeat(obs[..., None, :], self.k, axis=-2)
        self.act = np.zeros((*obs.shape[:-1], self.k - 1, self.act_dim))
        return self._flat()

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        self.obs = np.concatenate([self.obs[..., 1:, :], obs[..., None, :]], axis=-2)
        if self.k > 1:
            self.act = np.concatenate([self.act[..., 1:, :], action[..., None, : self.act_dim]], axis=-2)
        return self._flat()

    def _flat(self) -> np.ndarray:
        lead = self.obs.shape[:-2]
        return np.concatenate([self.obs.reshape(*lead, -1), self.act.reshape(*lead, -1)], axis=-1)


@dataclass(frozen=True)
class Windows:
    """D_E's rows as training windows: raw observations and actions, each row's window indices."""

    obs: torch.Tensor  # (M, obs_dim)
    act: torch.Tensor  # (M, act_dim)
    idx: torch.Tensor  # (M, k) observation rows
    aidx: torch.Tensor  # (M, k − 1) action rows, −1 before the start
    past_dim: int  # action dims in the input (0: observations alone)

    def draw(self, r: torch.Tensor, gen: torch.Generator, sigma_max: float, clean: float) -> torch.Tensor:
        """The flattened inputs of rows `r` (seeds, batch), each window's noise σ ~ U[0, sigma_max] (0 for a
        share `clean`)."""
        s = torch.rand(*r.shape, 1, 1, generator=gen) * sigma_max
        s = s * (torch.rand(*r.shape, 1, 1, generator=gen) >= clean)
        clean_obs = self.obs[self.idx[r]]
        window = clean_obs + s * torch.randn(clean_obs.shape, generator=gen)
        past = (self.act[self.aidx[r].clamp(min=0)] * (self.aidx[r] >= 0).unsqueeze(-1))[..., : self.past_dim]
        return torch.cat([window.flatten(2), past.flatten(2)], -1)


def train(
    policy: GaussianPolicy, windows: Windows, rows: np.ndarray, cfg: PolicyConfig, args: argparse.Namespace
) -> None:
    """BC's NLL, every seed its own minibatches of D_E's training rows, fresh noise every step."""
    gen = torch.Generator().manual_seed(args.seed)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    rows_t = torch.as_tensor(rows)
    for step in range(cfg.steps):
        r = rows_t[torch.randint(0, len(rows_t), (policy.net.n_models, cfg.batch_size), generator=gen)]
        loss = -policy.log_prob(windows.draw(r, gen, args.sigma_max, args.clean), windows.act[r]).mean(-1)
        opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        opt.step()
        if step % 5000 == 0:
            print(f"  step {step}: nll {loss.mean().item():.3f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--window", type=int, default=8)
    parser.add_argument("--sigma-max", type=float, default=0.25)
    parser.add_argument("--clean", type=float, default=0.25, help="share of training windows without noise")
    parser.add_argument("--no-actions", action="store_true", help="the window of observations alone")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--steps", type=int, default=None, help="default: params.yaml policy.steps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)  # a probe beside other jobs: more threads only contend
    params = load_params()
    cfg = params.policy if args.steps is None else dataclasses.replace(params.policy, steps=args.steps)
    data = load_offline(demos_dir(args.env), args.env)
    density = DensityModel.load(density_dir(args.env) / "density.npz")
    expert = np.flatnonzero(data.is_expert)
    rows = np.flatnonzero(~density.holdout[expert])  # positions within D_E of its training rows
    k, act_dim = args.window, data.action.shape[1]
    past_dim = 0 if args.no_actions else act_dim
    idx, aidx = (torch.as_tensor(a) for a in window_rows(data.episode[expert], k))
    windows = Windows(
        torch.as_tensor(data.obs[expert]), torch.as_tensor(data.action[expert]), idx, aidx, past_dim
    )
    mean = np.r_[np.tile(density.obs_mean, k), np.zeros((k - 1) * past_dim)]
    std = np.r_[np.tile(density.obs_std, k), np.ones((k - 1) * past_dim)]
    policy = GaussianPolicy(
        n_models=args.seeds,
        obs_dim=len(mean),
        act_dim=act_dim,
        hidden=cfg.hidden,
        seeds=list(range(args.seeds)),
        obs_mean=mean.astype(np.float32),
        obs_std=std.astype(np.float32),
        log_std_min=cfg.log_std_min,
        log_std_max=cfg.log_std_max,
    )
    t0 = time.monotonic()
    train(policy, windows, rows, cfg, args)
    print(f"trained {args.seeds} seeds × {cfg.steps} steps in {time.monotonic() - t0:.0f} s", flush=True)
    policy.eval()
    for sigma in params.evaluate.sigmas:
        returns = evaluate_policy(
            policy,
            args.env,
            sigma=sigma,
            space="raw",
            obs_std=density.obs_std,
            episodes=args.episodes,
            seed=TUNING_SEED,
            estimator=History(k, past_dim),
        )
        per_seed = d4rl_score(args.env, returns).mean(1)
        print(
            f"K={k}{' obs only' * args.no_actions} σmax={args.sigma_max} clean={args.clean} raw σ={sigma}: "
            f"{per_seed.mean():.1f} ± {per_seed.std(ddof=1) / np.sqrt(len(per_seed)):.1f} "
            f"{np.round(per_seed, 1).tolist()}",
            flush=True,
        )


if __name__ == "__main__":
    main()
