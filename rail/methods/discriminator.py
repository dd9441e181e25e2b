"""Training the discriminator d_φ(s, a) that tells expert from supplementary demonstrations.

RAIL: L = L_disc + λ(t) · L_reg, with L_reg pulling d towards the density-ratio target η̂ on D_O.
ISWBC: L = L_disc + g · E[‖∇_{(s,a)} logit‖²] (a gradient penalty), no regulariser.
Both: L_disc = E_{D_E}[−log d] + E_{D_S}[−c · log(1 − d)], d clipped to [0.01, 0.99].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from rail.errors import RailError
from rail.methods.losses import disc_loss, reg_lambda, reg_loss
from rail.models.nets import Discriminator


@dataclass(frozen=True)
class DiscSettings:
    steps: int
    batch_size: int
    lr: float
    regularise: bool  # RAIL's L_reg
    lambda_warm_steps: int
    grad_penalty: float  # ISWBC's gradient-penalty coefficient (0 = none)
    log_every: int = 500


@dataclass(frozen=True)
class Rows:
    """Tensors of one part of the data; `target` is η̂ (for D_O) or c (for D_S) where used."""

    obs: torch.Tensor
    action: torch.Tensor
    target: torch.Tensor | None = None

    @staticmethod
    def of(obs: np.ndarray, action: np.ndarray, target: np.ndarray | None = None) -> Rows:
        t = torch.as_tensor(target, dtype=torch.float32) if target is not None else None
        return Rows(torch.as_tensor(obs), torch.as_tensor(action), t)

    def take(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        return self.obs[idx], self.action[idx], None if self.target is None else self.target[idx]


def _gradient_penalty(disc: Discriminator, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    obs, action = obs.clone().requires_grad_(True), action.clone().requires_grad_(True)
    logit = disc.logit(obs, action)
    g_obs, g_act = torch.autograd.grad(logit.sum(), (obs, action), create_graph=True)
    return (g_obs.pow(2).sum(-1) + g_act.pow(2).sum(-1)).mean(-1)


@torch.no_grad()
def evaluate_discriminator(disc: Discriminator, expert: Rows, supp: Rows, all_rows: Rows) -> dict[str, float]:
    """Held-out accuracy on each side (d > 0.5 is 'expert') and the mean |d − η̂|, averaged over models."""
    n = disc.net.n_models

    def d(rows: Rows) -> torch.Tensor:
        return disc(rows.obs.expand(n, -1, -1), rows.action.expand(n, -1, -1))

    d_all = d(all_rows)
    return {
        "disc_acc_expert": float((d(expert) > 0.5).float().mean()),
        "disc_acc_supp": float((d(supp) < 0.5).float().mean()),
        "mean_abs_d_minus_eta": float((d_all - all_rows.target).abs().mean()),
        "d_expert_mean": float(d(expert).mean()),
    }


def train_discriminator(
    disc: Discriminator,
    *,
    expert: Rows,
    supp: Rows,
    all_rows: Rows,
    held_out: tuple[Rows, Rows, Rows],
    settings: DiscSettings,
    seed: int,
    desc: str,
) -> list[dict[str, float]]:
    """Train every model of the stack; returns one log row every `log_every` steps."""
    n, b = disc.net.n_models, settings.batch_size
    generator = torch.Generator().manual_seed(seed)
    optimiser = torch.optim.Adam(disc.parameters(), lr=settings.lr, fused=True)

    def draw(rows: Rows) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        return rows.take(torch.randint(0, len(rows.obs), (n, b), generator=generator))

    log: list[dict[str, float]] = []
    sums = {"L_disc": torch.zeros(n), "L_reg": torch.zeros(n), "grad_penalty": torch.zeros(n)}
    for step in tqdm(range(1, settings.steps + 1), desc=desc, unit="step", leave=False, mininterval=2.0):
        oe, ae, _ = draw(expert)
        os_, as_, c = draw(supp)
        parts = [(oe, ae), (os_, as_)]
        if settings.regularise:
            oo, ao, eta = draw(all_rows)
            parts.append((oo, ao))
        # one forward pass over every part of the minibatch: one larger matmul per layer is cheaper than three
        d = disc(torch.cat([p[0] for p in parts], 1), torch.cat([p[1] for p in parts], 1)).split(b, dim=1)
        l_disc = disc_loss(d[0], d[1], c)
        loss = l_disc
        lam = reg_lambda(step, settings.lambda_warm_steps) if settings.regularise else 0.0
        if settings.regularise:
            l_reg = reg_loss(d[2], eta)
            loss = loss + lam * l_reg
            sums["L_reg"] += l_reg.detach()
        if settings.grad_penalty > 0:
            gp = _gradient_penalty(disc, torch.cat([oe, os_], 1), torch.cat([ae, as_], 1))
            loss = loss + settings.grad_penalty * gp
            sums["grad_penalty"] += gp.detach()
        sums["L_disc"] += l_disc.detach()
        optimiser.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimiser.step()
        if step % settings.log_every == 0 or step == settings.steps:
            count = settings.log_every if step % settings.log_every == 0 else step % settings.log_every
            row = {"step": step, "lambda": lam, **{k: float(v.mean()) / count for k, v in sums.items()}}
            if not np.isfinite(list(row.values())).all():
                raise RailError(
                    f"{desc}: the discriminator loss became NaN/inf by step {step} (lower the learning rate)"
                )
            row |= evaluate_discriminator(disc, *held_out)
            log.append(row)
            for v in sums.values():
                v.zero_()
    return log


@torch.no_grad()
def discriminator_output(
    disc: Discriminator, obs: np.ndarray, action: np.ndarray, chunk: int = 65536
) -> np.ndarray:
    """d(s, a) of every model on every row: (N, M) float64."""
    n = disc.net.n_models
    parts = []
    for start in range(0, len(obs), chunk):
        o = torch.as_tensor(obs[start : start + chunk]).expand(n, -1, -1)
        a = torch.as_tensor(action[start : start + chunk]).expand(n, -1, -1)
        parts.append(disc(o, a).double().numpy())
    return np.concatenate(parts, axis=1)
