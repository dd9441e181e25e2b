"""Stable BC (Mehta et al., arXiv 2408.06246; `VT-Collab/Stable-BC`): BC on D_E plus a penalty on the unstable
eigenvalues of the closed loop the policy makes with a model of the dynamics,

    L = E_B[−log π(a|s)] + λ · Σ_{s ∈ B} Σ_i ReLU(Re eig_i(A(s))),   A(s) = ∂F(s, μ(s)) / ∂s  (total derivative),

F the continuous-time dynamics ṡ = F(s, a) (sim-quadrotor/train_model.py:88-113). The reference knows F in
closed form and has no MuJoCo code: here F = f̂/dt, f̂ CCIL's learned Δs model (one per seed), dt the env's
control period, so that A and λ keep the reference's units (1/s).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch
from tqdm import tqdm

from rail.config import PolicyConfig, _check
from rail.envs import make_env
from rail.errors import RailError
from rail.methods.bc import IndexSampler
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import new_policy
from rail.models.dynamics import CCIL_DYNAMICS, DynamicsModel, DynamicsSettings, dynamics_for, fit_dynamics
from rail.models.nets import GaussianPolicy

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings:
    lam: float = 1e-4  # λ (sim-quadrotor/train_model.py:148; the paper's full-state Eq. 7)
    # [decision] second: A = (∂f̂/∂s)/dt, the continuous-time Jacobian of the reference; step: ∂f̂/∂s itself
    time_unit: Literal["second", "step"] = "second"
    # the dynamics model per env: CCIL's, as for CCIL (an entry given replaces CCIL's for that env)
    dynamics: dict[str, DynamicsSettings] = field(default_factory=lambda: dict(CCIL_DYNAMICS))

    def __post_init__(self) -> None:
        _check(self.lam >= 0, "lam", "must be >= 0")
        object.__setattr__(self, "dynamics", {**CCIL_DYNAMICS, **self.dynamics})


def closed_loop_jacobian(dynamics: DynamicsModel, policy: GaussianPolicy, s: torch.Tensor) -> torch.Tensor:
    """A = ∂f̂(s, μ(s))/∂s = ∂f̂/∂s + ∂f̂/∂a · ∂μ/∂s, (N, B, obs, obs), differentiable in the policy.

    f̂ is a ReLU MLP: its Jacobian is constant between kinks, so it is taken without a graph, and only ∂μ/∂s
    (the chain of the policy's weights and masks) carries the gradient; exact almost everywhere.
    """
    mean, _ = policy(s)
    with torch.no_grad():
        j_s, j_a = dynamics.jacobian(s, mean.detach())
    d_mean = policy.net.jacobian(policy.z(s), slice(0, policy.act_dim)) / policy.z.std  # (N, B, act, obs)
    return j_s + j_a @ d_mean


def eigen_penalty(a: torch.Tensor, lam: float, where: str) -> torch.Tensor:
    """λ · Σ_i ReLU(Re eig_i(a)) per matrix of `a` (..., d, d). eigvals, not eig: its gradient needs no
    eigenvector derivatives, which are the unstable part near repeated eigenvalues (torch.linalg.eig docs)."""
    if not torch.isfinite(a).all():
        raise RailError(
            f"{where}: the closed-loop Jacobian has NaN/inf entries (the dynamics model or policy diverged)"
        )
    real = torch.linalg.eigvals(a).real
    if not torch.isfinite(real).all():
        raise RailError(f"{where}: an eigenvalue of the closed-loop Jacobian is NaN/inf")
    return lam * torch.relu(real).sum(-1)


def control_period(env_id: str) -> float:
    env = make_env(env_id)
    try:
        return float(env.unwrapped.dt)
    finally:
        env.close()


def train_stable_bc(
    policy: GaussianPolicy,
    dynamics: DynamicsModel,
    obs: np.ndarray,
    action: np.ndarray,
    *,
    lam: float,
    dt: float,
    cfg: PolicyConfig,
    seed: int,
    desc: str,
) -> list[dict[str, float]]:
    """Every model of `policy` with model k of `dynamics`; uniform minibatches of D_E, as the other BCs."""
    n = policy.net.n_models
    dynamics.requires_grad_(False)
    generator = torch.Generator().manual_seed(seed)
    obs_t, act_t = torch.as_tensor(obs), torch.as_tensor(action)
    sample = IndexSampler(n, len(obs), None, generator)
    optimiser = torch.optim.Adam(policy.parameters(), lr=cfg.lr, fused=True)
    log: list[dict[str, float]] = []
    running = torch.zeros(3, n)  # nll, penalty, share of states with an unstable eigenvalue
    for step in tqdm(range(1, cfg.steps + 1), desc=desc, unit="step", leave=False, mininterval=2.0):
        idx = sample(cfg.batch_size)
        s = obs_t[idx]
        nll = -policy.log_prob(s, act_t[idx]).mean(-1)
        penalty = eigen_penalty(closed_loop_jacobian(dynamics, policy, s) / dt, lam, f"{desc} step {step}")
        loss = nll + penalty.sum(-1)  # summed over the batch, as the reference (train_model.py:111)
        optimiser.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimiser.step()
        running += torch.stack(
            [nll.detach(), penalty.detach().sum(-1), (penalty.detach() > 0).float().mean(-1)]
        )
        if step % cfg.log_every == 0 or step == cfg.steps:
            mean = running / (cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every)
            if not torch.isfinite(mean).all():
                raise RailError(f"{desc}: the Stable BC loss became NaN/inf by step {step} (lower the lr)")
            log.append(
                {
                    "step": step,
                    "loss": float(mean[0].mean()),
                    "loss_min": float(mean[0].min()),
                    "loss_max": float(mean[0].max()),
                    "penalty": float(mean[1].mean()),
                    "unstable_share": float(mean[2].mean()),
                }
            )
            running.zero_()
    return log


def dynamics_settings(options: Settings, env_id: str, where: str) -> DynamicsSettings:
    return dynamics_for(options.dynamics, env_id, where)


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: Settings, desc: str
) -> Fitted:
    env_id, data = train.data.env_id, train.data
    dynamics = train.dynamics  # the grid's shared model, else this method's own
    if dynamics is None:
        dynamics = fit_dynamics(train, dynamics_settings(options, env_id, desc), seeds=seeds, desc=desc)
    dynamics.check_dims(data.obs.shape[1], data.action.shape[1], seeds, desc)
    rows = np.flatnonzero(train.train & data.is_expert)
    policy = new_policy(train, cfg, seeds)
    dt = control_period(env_id) if options.time_unit == "second" else 1.0
    log = train_stable_bc(
        policy,
        dynamics,
        data.obs[rows],
        data.action[rows],
        lam=options.lam,
        dt=dt,
        cfg=cfg,
        seed=seeds[0],
        desc=desc,
    )
    return Fitted(policy, log, len(rows), None, {"dynamics": dynamics.report, "dt": dt})
