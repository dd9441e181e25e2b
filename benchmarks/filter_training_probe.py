"""Probe (issue 15): the Kalman filter's process model trained end-to-end through the filter.

    .venv/bin/python benchmarks/filter_training_probe.py [--env Hopper-v5] [--steps 1500] [--window 48]

bc-kalman's learned process model is trained for one-step error on clean states, and the filter trusts it by
one measured variance per dim × 16. Neither is what the filter needs: its model is stepped from the filter's
own estimates, and the variance it is trusted with sets how much of each noisy observation is kept. Here the
model (initialised as the grid trains it) and a log process-noise variance per learned dim are trained
together by backpropagating through the EKF: windows of D_O's training episodes, their observations plus
N(0, (s · shape)²) with s ~ U[0, sigma_max] per window (`raw` or `std` shape, in turns), filtered with the
true noise variance (the online filter estimates it), the loss the z-scored squared error of every estimate
after a burn-in against the clean observation. No expert label and no true state beyond D_O's own rows.

Then bc-expert's policies (seeds stacked, params.yaml `policy`) act on both filters, the grid's and the
trained one, on tuning episodes of evaluation seed 8919 (not the protocol's), `raw` noise, the filter told
nothing (its noise estimate is Mehra's, as in the grid). Data: the grid's data set of the env (paper.yaml,
built into data/grid if absent); models are cached in --cache.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from rail.config import load_params
from rail.envs import d4rl_score
from rail.evaluation import evaluate_policy
from rail.grid import tasks
from rail.grid.run import plan
from rail.grid.spec import load_paper
from rail.grid.store import ResultStore
from rail.methods.offline import TrainingSet, bc_expert, bc_kalman
from rail.models.dynamics import DynamicsModel, fit_dynamics
from rail.models.kalman import KalmanSpec, Structure, fit_kalman

TUNING_SEED = 8919  # the probes' evaluation seed (docs/kalman.md), not the protocol's


def grid_data(env_id: str) -> TrainingSet:
    """The grid's data set of `env_id` (its main one), from this machine's cache or built into it."""
    paper = load_paper(Path("paper.yaml"))
    grid = plan(dataclasses.replace(paper, envs=[env_id]), load_params(), ResultStore(Path(paper.results)))
    spec = next(t.data for t in grid.tasks if t.name == "prepare" and not t.data.name)
    return tasks.prepare(spec, paper.cache).carry


class TorchFilter(torch.nn.Module):
    """`rail.models.kalman.KalmanEstimator`'s EKF in torch, differentiable in the process model and in the
    learned dims' process noise, told the true noise variance r (N, B, d)."""

    def __init__(self, s: Structure, model: DynamicsModel, q_scale: float) -> None:
        super().__init__()
        self.s, self.model = s, model
        as_long = lambda x: torch.as_tensor(x, dtype=torch.long)  # noqa: E731
        self.pos, self.vel, self.learned = as_long(s.pos), as_long(s.vel), as_long(s.learned)
        self.vel_in_learned = as_long(np.searchsorted(s.learned, s.vel))
        d = len(s.prior_mean)
        self.eye = torch.eye(d, dtype=torch.float64)
        kin = np.zeros((len(s.pos), d))
        kin[np.arange(len(s.pos)), s.pos] = 1.0
        kin[np.arange(len(s.pos)), s.vel] += s.dt
        self.kin_rows = torch.as_tensor(kin)
        self.log_q = torch.nn.Parameter(torch.as_tensor(np.log(q_scale * s.q_learned))[:, None])  # (N, 1, m)
        self.q_kin = torch.as_tensor(q_scale * s.q_kin)
        self.q_kin_clipped = torch.as_tensor(q_scale * s.q_kin_clipped)
        self.v_clip = torch.as_tensor(s.v_clip)

    def step(
        self, x: torch.Tensor, P: torch.Tensor, a: torch.Tensor, obs: torch.Tensor, r: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        s, model = self.s, self.model
        xf, af = x.float(), a.float()
        delta = model.residual(xf, af)[..., self.learned].double()
        jac = model.jacobian(xf, af)[0][..., self.learned, :].double()
        x1 = x.index_add(-1, self.learned, delta)
        v, v_next = x[..., self.vel], x1[..., self.vel]
        x_pred = x1.index_copy(-1, self.pos, x[..., self.pos] + s.dt / 2 * (v + v_next))
        F = self.eye.expand(*x.shape[:-1], -1, -1)
        F = F.index_copy(-2, self.learned, self.eye[self.learned] + jac)
        F = F.index_copy(-2, self.pos, self.kin_rows + s.dt / 2 * jac[..., self.vel_in_learned, :])
        clipped = (torch.maximum(v.abs(), v_next.abs()) >= self.v_clip - 3 * r[..., self.vel].sqrt()).detach()
        q = torch.zeros_like(x).index_copy(-1, self.learned, self.log_q.exp().expand(*x.shape[:-1], -1))
        q = q.index_copy(-1, self.pos, torch.where(clipped, self.q_kin_clipped, self.q_kin))
        P_pred = F @ P @ F.transpose(-1, -2) + torch.diag_embed(q)
        S = P_pred + torch.diag_embed(r)
        K = torch.linalg.solve(S, P_pred).transpose(-1, -2)
        x_new = x_pred + (K @ (obs - x_pred)[..., None])[..., 0]
        P_new = P_pred - K @ P_pred
        return x_new, (P_new + P_new.transpose(-1, -2)) / 2

    def forward(self, noisy: torch.Tensor, act: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """Estimates (N, B, T, d) of windows (N, B, T, d) whose first estimate is the first observation."""
        x, P = noisy[:, :, 0], torch.diag_embed(r)
        out = [x]
        for t in range(1, noisy.shape[2]):
            x, P = self.step(x, P, act[:, :, t - 1], noisy[:, :, t], r)
            out.append(x)
        return torch.stack(out, 2)


def window_starts(train: TrainingSet, length: int, rows: np.ndarray) -> np.ndarray:
    """Starts of the windows of `length` rows that stay in one episode and in `rows` (a mask of D_O)."""
    data, first = train.data, np.arange(len(train.data) - length)
    same = data.episode[first] == data.episode[first + length - 1]
    return first[same & rows[first] & rows[first + length - 1]]


def noisy_windows(
    obs: torch.Tensor,
    starts: torch.Tensor,
    length: int,
    std: torch.Tensor,
    sigma_max: float,
    gen: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(row indices, clean, noisy observations, noise variance) of windows at `starts` (N, B): σ ~ U[0,
    sigma_max] per window (or exactly sigma_max when negative), `raw` or `std` shape in turns at random."""
    idx = starts[..., None] + torch.arange(length)
    clean = obs[idx]
    n, b = starts.shape
    shape = torch.where(torch.rand(n, b, 1, generator=gen) < 0.5, torch.ones_like(std), std)
    sigma = (
        torch.rand(n, b, 1, generator=gen) * sigma_max
        if sigma_max >= 0
        else torch.full((n, b, 1), -sigma_max)
    )
    scale = sigma * shape
    noisy = clean + scale[:, :, None] * torch.randn(clean.shape, generator=gen, dtype=torch.float64)
    return idx, clean, noisy, torch.clamp(scale**2, min=1e-8)


@torch.no_grad()
def heldout_error(
    filt: TorchFilter, train: TrainingSet, args: argparse.Namespace, expert: bool, policy: torch.nn.Module
) -> str:
    """Both losses of `estimate_loss` after the burn-in on held-out windows (of D_E, or of all D_O), at
    `raw`-or-`std` noise of σ = 0.1 and 0.2, the same windows and draws for every filter."""
    data, n = train.data, filt.log_q.shape[0]
    rows = ~train.train & (data.is_expert if expert else True)
    starts = torch.as_tensor(window_starts(train, args.window, rows))
    obs, act = (torch.as_tensor(x, dtype=torch.float64) for x in (data.obs, data.action))
    std = torch.as_tensor(train.density.obs_std, dtype=torch.float64)
    out = []
    for sigma in (0.1, 0.2):
        gen = torch.Generator().manual_seed(args.seed + 1)
        pick = starts[torch.randint(0, len(starts), (1, 64), generator=gen)].expand(n, -1)
        idx, clean, noisy, r = noisy_windows(obs, pick, args.window, std, -sigma, gen)
        estimate, clean = filt(noisy, act[idx], r)[:, :, args.burn_in :], clean[:, :, args.burn_in :]
        state, action = (estimate_loss(estimate, clean, std, p).mean().item() for p in (None, policy))
        out.append(f"σ={sigma}: state {state:.4f}, action {action:.4f}")
    return ("D_E " if expert else "D_O ") + ", ".join(out)


def estimate_loss(
    estimate: torch.Tensor, clean: torch.Tensor, std: torch.Tensor, policy: torch.nn.Module | None
) -> torch.Tensor:
    """Per seed (N,): the z-scored squared error of the estimates (`policy` None), or the squared error of the
    policy's mean action on the estimates against its action on the clean rows: the error that moves the
    policy, weighted by how much its action depends on each dim where it acts."""
    if policy is None:
        return (((estimate - clean) / std) ** 2).mean((1, 2, 3))
    n, b, t, d = estimate.shape
    on_estimate = policy(estimate.reshape(n, b * t, d).float())[0]
    with torch.no_grad():
        on_clean = policy(clean.reshape(n, b * t, d).float())[0]
    return ((on_estimate - on_clean) ** 2).mean((1, 2))


def train_filter(
    filt: TorchFilter,
    train: TrainingSet,
    args: argparse.Namespace,
    seeds: list[int],
    policy: torch.nn.Module | None,
) -> list[float]:
    data, n = train.data, len(seeds)
    starts = torch.as_tensor(window_starts(train, args.window, train.train))
    expert = torch.as_tensor(window_starts(train, args.window, train.train & data.is_expert))
    obs, act = (torch.as_tensor(x, dtype=torch.float64) for x in (data.obs, data.action))
    std = torch.as_tensor(train.density.obs_std, dtype=torch.float64)
    gen = torch.Generator().manual_seed(args.seed)
    groups = [{"params": [filt.log_q], "lr": args.q_lr}]
    if not args.freeze_model:
        groups.append({"params": list(filt.model.parameters()), "lr": args.lr})
    optimiser = torch.optim.Adam(groups)
    losses = []
    for step in range(1, args.steps + 1):
        pick = torch.randint(0, len(starts), (n, args.batch), generator=gen)
        from_expert = torch.rand(n, args.batch, generator=gen) < args.expert_share
        chosen = torch.where(
            from_expert, expert[torch.randint(0, len(expert), (n, args.batch), generator=gen)], starts[pick]
        )
        idx, clean, noisy, r = noisy_windows(obs, chosen, args.window, std, args.sigma_max, gen)
        estimate = filt(noisy, act[idx], r)[:, :, args.burn_in :]
        # per seed: each seed's model learns from its loss alone
        loss = estimate_loss(estimate, clean[:, :, args.burn_in :], std, policy)
        optimiser.zero_grad(set_to_none=True)
        loss.sum().backward()
        torch.nn.utils.clip_grad_norm_(filt.model.parameters(), 10.0)
        optimiser.step()
        losses.append(float(loss.detach().mean()))
        if step % 50 == 0 or step == 1:
            print(f"  step {step}: {args.loss} loss {np.mean(losses[-50:]):.4f}", flush=True)
    return losses


def scores(
    policy: torch.nn.Module, env_id: str, spec: KalmanSpec, obs_std: np.ndarray, args, told: bool = False
) -> str:
    """bc-expert's scores on the filter `spec` at each of `args.sigmas`, `raw` noise; `told`: the filter is
    given the noise variance σ² of every dim instead of estimating it (a control, not the protocol)."""
    out = []
    for sigma in args.sigmas:
        told_noise = np.full(len(obs_std), sigma**2) if told else None
        returns = evaluate_policy(
            policy, env_id, sigma=sigma, space="raw", obs_std=obs_std, episodes=args.episodes,
            seed=TUNING_SEED, estimator=dataclasses.replace(spec, told_noise=told_noise),
        )  # fmt: skip
        per_seed = d4rl_score(env_id, returns).mean(1)
        out.append(f"σ={sigma}: {per_seed.mean():.1f} {np.round(per_seed, 1).tolist()}")
    return "; ".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--batch", type=int, default=32, help="windows per seed and step")
    parser.add_argument("--window", type=int, default=48)
    parser.add_argument("--burn-in", type=int, default=8)
    parser.add_argument("--sigma-max", type=float, default=0.25)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--q-lr", type=float, default=1e-2)
    parser.add_argument("--expert-share", type=float, default=0.0, help="share of windows drawn from D_E")
    parser.add_argument(
        "--loss",
        choices=["state", "action"],
        default="state",
        help="state: the estimates' z-scored error; action: bc-expert's action error on them",
    )
    parser.add_argument("--freeze-model", action="store_true", help="train the process noise alone")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.1, 0.2])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--told-sigma", action="store_true", help="also score each filter told the test noise (a control)"
    )
    parser.add_argument("--cache", type=Path, default=Path("/tmp/filter_probe"))
    args = parser.parse_args()
    torch.set_num_threads(1)  # a probe beside other jobs: more threads only contend
    params, seeds = load_params(), list(range(args.seeds))
    train = grid_data(args.env)
    options = bc_kalman.Settings()
    args.cache.mkdir(parents=True, exist_ok=True)
    cached = args.cache / f"{args.env}-{args.seeds}.pt"
    if cached.exists():
        policy, model = torch.load(cached, weights_only=False)
    else:
        policy = bc_expert.fit(
            train, params.policy, seeds=seeds, weighting="", options=None, desc="bc"
        ).policy
        model = fit_dynamics(train, options.dynamics, seeds=seeds, desc="filter", anneal=True)
        torch.save((policy, model), cached)
    policy.eval().requires_grad_(False)
    grid_spec = fit_kalman(train.data, train.train, model, min_rate=options.min_rate, q_scale=16.0)
    obs_std = train.density.obs_std
    print(f"grid filter: {scores(policy, args.env, grid_spec, obs_std, args)}", flush=True)
    if args.told_sigma:
        print(f"grid filter, told σ: {scores(policy, args.env, grid_spec, obs_std, args, True)}", flush=True)
    tuned = DynamicsModel(**model.kwargs, **{k: v.numpy() for k, v in model.named_buffers() if k != "mask"})
    tuned.load_state_dict(model.state_dict())
    filt = TorchFilter(grid_spec.structure, tuned, options.process_noise_scale)
    for expert in (True, False):
        print(f"  grid filter, held-out {heldout_error(filt, train, args, expert, policy)}", flush=True)
    t0 = time.monotonic()
    train_filter(filt, train, args, seeds, policy if args.loss == "action" else None)
    print(f"trained through the filter: {args.steps} steps in {time.monotonic() - t0:.0f} s", flush=True)
    q = (filt.log_q.detach().exp()[:, 0] / options.process_noise_scale).numpy()
    for expert in (True, False):
        print(f"  trained filter, held-out {heldout_error(filt, train, args, expert, policy)}", flush=True)
    print(f"  learned q / measured: {np.round(q / grid_spec.structure.q_learned, 2).tolist()}", flush=True)
    structure = dataclasses.replace(grid_spec.structure, q_learned=q)
    spec = dataclasses.replace(grid_spec, structure=structure, dynamics=tuned)
    print(f"trained filter: {scores(policy, args.env, spec, obs_std, args)}", flush=True)
    if args.told_sigma:
        print(f"trained filter, told σ: {scores(policy, args.env, spec, obs_std, args, True)}", flush=True)


if __name__ == "__main__":
    main()
