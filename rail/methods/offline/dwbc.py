"""DWBC (Xu et al., ICML 2022; reference ryanxhr/DWBC `algos/DWBC.py`): a discriminator trained jointly with
the policy by positive-unlabelled (PU) learning, on (s, a) and the policy's own detached log π(a|s), weights
the policy's NLL on D_E and on D_O (here D_S, the unlabelled set).

L_D = E_E[−log d] + (1/η)·E_O[−log(1 − d)] − E_E[−log(1 − d)]          (DWBC.py:130-132)
L_π = E_E[−log π · (α − η/(d(1 − d)) − 1)] + E_O[−log π · w_O],       (DWBC.py:141-148)
w_O = d/(1 − d) where d ≥ 0.5, else 0 (DWBC.py:143: d_O < 0.5 is set to 0, so 1/(1 − 0) − 1 = 0).
Decisions against the reference: docs/baselines/dwbc.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from rail.config import PolicyConfig, _check
from rail.envs import episode_seed
from rail.errors import RailError
from rail.methods.bc import IndexSampler
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import new_policy
from rail.models.mlp import StackedMLP
from rail.models.nets import LOG_2PI, GaussianPolicy

DISCRIMINATOR = None  # DWBC trains its own discriminator jointly, inside fit


@dataclass(frozen=True)
class Settings:
    """DWBC's own settings (params.yaml `methods: {dwbc: {...}}`); defaults are the reference's."""

    alpha: float = 7.5  # weight of plain BC on D_E (DWBC.py:84, main.py:50)
    eta: float = 0.5  # PU class prior: the share of expert-like rows assumed in D_O (DWBC.py:86, main.py:52)
    pu: bool = True  # False: the reference's --no_pu ablation, plain BCE of D_E against D_O (DWBC.py:125-128)
    d_update_every: int = 100  # the discriminator's optimiser steps every this many steps (DWBC.py:87, 135)
    batch_size: int = 256  # rows from D_E and as many from D_O per step (main.py:49, DWBC.py:112-113)
    lr: float = 1e-4  # the policy's Adam (DWBC.py:91)
    weight_decay: float = 5e-3  # the policy's Adam only (coupled L2, torch's Adam); DWBC.py:91
    disc_lr: float = 1e-4  # the discriminator's Adam, no weight decay (DWBC.py:94)
    d_min: float = 0.1  # d clipped to [d_min, d_max] (DWBC.py:75)
    d_max: float = 0.9
    accept_d: float = 0.5  # rows of D_O with d below this get weight 0 (DWBC.py:143)
    log_pi_min: float = (
        -20.0
    )  # log π per action dim clipped to [min, max], rescaled to [0, 1] (DWBC.py:16-17)
    log_pi_max: float = 10.0
    disc_branch: int = 128  # width of each input branch: (s, a) and log π (DWBC.py:63-64)
    disc_hidden: int = 256  # the trunk after the two branches are concatenated (DWBC.py:65)

    def __post_init__(self) -> None:
        _check(0 < self.eta < 1, "eta", "must be in (0, 1)")
        _check(self.d_update_every >= 1, "d_update_every", "must be >= 1")
        _check(self.batch_size >= 1, "batch_size", "must be >= 1")
        _check(self.lr > 0 and self.disc_lr > 0, "lr", "lr and disc_lr must be > 0")
        _check(self.weight_decay >= 0, "weight_decay", "must be >= 0")
        _check(0 < self.d_min < self.d_max < 1, "d_min", "need 0 < d_min < d_max < 1")
        _check(self.log_pi_min < self.log_pi_max, "log_pi_min", "must be < log_pi_max")
        _check(self.disc_branch >= 1 and self.disc_hidden >= 1, "disc_hidden", "widths must be >= 1")


class PUDiscriminator(nn.Module):
    """d(s, a, log π) of the reference (DWBC.py:59-76), seeds stacked: ReLU(W1·[z(s), a]) and ReLU(W2·log π)
    concatenated, one ReLU layer, a sigmoid, clipped. The caller z-scores s (the reference's states are)."""

    def __init__(self, n_models: int, obs_dim: int, act_dim: int, seeds: list[int], s: Settings) -> None:
        super().__init__()

        def layer_seeds(name: str) -> list[int]:
            return [episode_seed(k, f"dwbc/discriminator/{name}", 0) for k in seeds]

        self.sa = StackedMLP(n_models, [obs_dim + act_dim, s.disc_branch], layer_seeds("sa"))
        self.log_pi = StackedMLP(n_models, [act_dim, s.disc_branch], layer_seeds("log_pi"))
        self.trunk = StackedMLP(n_models, [2 * s.disc_branch, s.disc_hidden, 1], layer_seeds("trunk"))
        self.d_min, self.d_max = s.d_min, s.d_max

    def forward(self, z_obs: torch.Tensor, action: torch.Tensor, log_pi: torch.Tensor) -> torch.Tensor:
        """(N, B, ·) each -> d (N, B) in [d_min, d_max]."""
        h = torch.cat(
            [torch.relu(self.sa(torch.cat([z_obs, action], -1))), torch.relu(self.log_pi(log_pi))], -1
        )
        return torch.sigmoid(self.trunk(h)).squeeze(-1).clamp(self.d_min, self.d_max)


def log_pi_dims(policy: GaussianPolicy, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """log π(a|s) per action dimension, (N, B, act_dim): the discriminator's extra input is per dimension
    (DWBC.py:52-56, 118-123); the sum over dimensions is log π."""
    mean, log_std = policy(obs)
    mean, log_std = mean.float(), log_std.float()
    return -0.5 * ((action - mean) / log_std.exp()) ** 2 - log_std - 0.5 * LOG_2PI


def rescale_log_pi(log_pi: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Clip to [lo, hi] and map to [0, 1], detached: d must not train the policy through it (DWBC.py:118-123)."""
    return ((log_pi.clamp(lo, hi) - lo) / (hi - lo)).detach()


def pu_loss(d_expert: torch.Tensor, d_supp: torch.Tensor, eta: float, pu: bool = True) -> torch.Tensor:
    """Per model: E_E[−log d] + (1/η)·E_O[−log(1 − d)] − E_E[−log(1 − d)] (DWBC.py:130-132);
    pu=False: E_E[−log d] + E_O[−log(1 − d)] (DWBC.py:126-128). Batches of the same size, as there."""
    if not pu:
        return -torch.log(d_expert).mean(-1) - torch.log1p(-d_supp).mean(-1)
    return (
        -torch.log(d_expert).mean(-1) - torch.log1p(-d_supp).mean(-1) / eta + torch.log1p(-d_expert).mean(-1)
    )


def policy_weights(
    d_expert: torch.Tensor, d_supp: torch.Tensor, *, alpha: float, eta: float, accept_d: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The weights of −log π in L_π, from detached d (DWBC.py:141-148):
    D_E: α − (η/(d(1 − d)) + 1) (the α·BC term minus the reference's corr_loss_e);
    D_O: 1/(1 − d) − 1 = d/(1 − d) where d ≥ accept_d, and 0 below (d set to 0 there, DWBC.py:143)."""
    d_expert, d_supp = d_expert.detach(), d_supp.detach()
    w_expert = alpha - (eta / (d_expert * (1.0 - d_expert)) + 1.0)
    d_supp = torch.where(d_supp < accept_d, torch.zeros_like(d_supp), d_supp)
    return w_expert, 1.0 / (1.0 - d_supp) - 1.0


def policy_loss(
    nll_expert: torch.Tensor, nll_supp: torch.Tensor, w_expert: torch.Tensor, w_supp: torch.Tensor
) -> torch.Tensor:
    """L_π per model: mean_E(w_E · nll) + mean_O(w_O · nll) (DWBC.py:148, the three means regrouped)."""
    return (w_expert * nll_expert).mean(-1) + (w_supp * nll_supp).mean(-1)


def _check_finite(desc: str, step: int, sums: dict[str, torch.Tensor]) -> None:
    for name, value in sums.items():
        if not torch.isfinite(value).all():
            raise RailError(
                f"{desc}: DWBC's {name} became NaN/inf by step {step} (lower methods.dwbc.lr or disc_lr)"
            )


def fit(
    train: TrainingSet,
    cfg: PolicyConfig,
    *,
    seeds: list[int],
    weighting: str,
    options: Settings | None,
    desc: str,
) -> Fitted:
    """DWBC on D_E (expert rows) and D_O (supplementary rows), training rows only, every seed at once."""
    s = options or Settings()
    if weighting != cfg.weighting:
        raise RailError(f"{desc}: DWBC weights the NLL itself; 'dwbc-{weighting}' is not a method")
    data, rows = train.data, train.train
    expert, supp = np.flatnonzero(rows & data.is_expert), np.flatnonzero(rows & ~data.is_expert)
    if len(expert) == 0 or len(supp) == 0:
        raise RailError(
            f"{desc}: DWBC needs expert and supplementary training rows (has {len(expert)}, {len(supp)})"
        )
    policy = new_policy(train, cfg, seeds)
    n = len(seeds)
    disc = PUDiscriminator(n, data.obs.shape[1], data.action.shape[1], seeds, s)
    p_opt = torch.optim.Adam(policy.parameters(), lr=s.lr, weight_decay=s.weight_decay, fused=True)
    d_opt = torch.optim.Adam(disc.parameters(), lr=s.disc_lr, fused=True)
    obs_e, act_e = torch.as_tensor(data.obs[expert]), torch.as_tensor(data.action[expert])
    obs_o, act_o = torch.as_tensor(data.obs[supp]), torch.as_tensor(data.action[supp])
    generator = torch.Generator().manual_seed(seeds[0])
    draw_e = IndexSampler(n, len(expert), None, generator)
    draw_o = IndexSampler(n, len(supp), None, generator)
    b = s.batch_size
    names = ("loss", "policy_loss", "d_loss", "d_expert", "d_supp", "supp_weight_zero")
    sums = {k: torch.zeros(n) for k in names}
    log: list[dict[str, float]] = []
    for step in tqdm(range(1, cfg.steps + 1), desc=desc, unit="step", leave=False, mininterval=2.0):
        ie, io = draw_e(b), draw_o(b)
        obs, act = torch.cat([obs_e[ie], obs_o[io]], 1), torch.cat([act_e[ie], act_o[io]], 1)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.precision == "bfloat16"):
            lp = log_pi_dims(policy, obs, act)
        update = step % s.d_update_every == 0  # the reference's total_it starts at 1 (DWBC.py:109, 135)
        with torch.set_grad_enabled(update):
            d = disc(policy.z(obs), act, rescale_log_pi(lp, s.log_pi_min, s.log_pi_max))
            d_e, d_o = d.split(b, 1)
            d_loss = pu_loss(d_e, d_o, s.eta, s.pu)
        if update:
            d_opt.zero_grad(set_to_none=True)
            d_loss.sum().backward()
            d_opt.step()
        nll_e, nll_o = (-lp.sum(-1)).split(b, 1)
        w_e, w_o = policy_weights(d_e, d_o, alpha=s.alpha, eta=s.eta, accept_d=s.accept_d)
        p_loss = policy_loss(nll_e, nll_o, w_e, w_o)
        p_opt.zero_grad(set_to_none=True)
        p_loss.sum().backward()
        p_opt.step()
        parts = (nll_e.mean(-1), p_loss, d_loss, d_e.mean(-1), d_o.mean(-1), (w_o == 0).float().mean(-1))
        for k, v in zip(names, parts, strict=True):
            sums[k] += v.detach()
        if step % cfg.log_every == 0 or step == cfg.steps:
            count = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
            _check_finite(desc, step, sums)
            means = {k: v / count for k, v in sums.items()}
            row = {"step": step, **{k: float(v.mean()) for k, v in means.items()}}
            log.append(row | {"loss_min": float(means["loss"].min()), "loss_max": float(means["loss"].max())})
            for v in sums.values():
                v.zero_()
    return Fitted(policy, log, len(expert) + len(supp), "multiply")
