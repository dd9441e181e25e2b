"""Training the discriminator d_φ(s, a) that tells expert from supplementary demonstrations.

RAIL: L = L_disc + λ(t) · L_reg, with L_reg pulling d towards the density-ratio target η̂ on D_O;
L_disc = E_{D_E}[−log d] + E_{D_S}[−c · log(1 − d)], d clipped to [0.01, 0.99].
ISWBC (liziniu/ISWBC, mujoco/iswbc.py): D_E against the union D_O = D_E ∪ D_S, L_disc on the logits, plus
g · E[(‖∇_x cost(x)‖ − 1)²] on interpolates x (docs/baselines/iswbc.md). `DiscLoss` says which.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch
from tqdm import tqdm

from rail.config import DiscriminatorConfig
from rail.data.offline import OfflineData
from rail.envs import episode_seed
from rail.errors import RailError
from rail.methods.density import DensityModel
from rail.methods.losses import (
    bc_weights,
    disc_loss,
    disc_loss_logits,
    iswbc_cost,
    one_centred_penalty,
    reg_lambda,
    reg_loss,
)
from rail.models.nets import Discriminator

MAX_EVAL_ROWS = 5000  # held-out rows per side the log measures on


@dataclass(frozen=True)
class DiscSetup:
    """A method's own network, optimiser, batch and clip in place of the `discriminator` group's (None: the
    group's)."""

    hidden: list[int] | None = None
    lr: float | None = None
    batch_size: int | None = None  # per side: positives and negatives each
    clip: float | None = None

    def apply(self, cfg: DiscriminatorConfig) -> DiscriminatorConfig:
        changes = {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
        return dataclasses.replace(cfg, **changes) if changes else cfg


@dataclass(frozen=True)
class DiscLoss:
    """What a method's discriminator is trained on and with (its module's `discriminator_loss`); the defaults
    are RAIL's."""

    regularise: bool  # RAIL's λ(t) · L_reg
    grad_penalty: float  # the gradient-penalty coefficient (0 = none)
    negatives: Literal["supp", "all"] = "supp"  # D_S, or the union D_O = D_E ∪ D_S (ISWBC)
    # zero_centred: E‖∇_(s,a) logit‖² on the minibatch, (s, a) raw; one_centred: ISWBC's (‖∇_x cost‖ − 1)²
    # on interpolates x between positives and negatives and between negatives, x = (z-scored s, a)
    penalty: Literal["zero_centred", "one_centred"] = "zero_centred"
    from_logits: bool = False  # L_disc on the unclipped sigmoid (BCE on logits) instead of the clipped d
    setup: DiscSetup = field(default_factory=DiscSetup)


@dataclass(frozen=True)
class DiscSettings:
    steps: int
    batch_size: int
    lr: float
    loss: DiscLoss
    lambda_warm_steps: int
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


def _interpolated_penalty(
    disc: Discriminator,
    positives: tuple[torch.Tensor, torch.Tensor],
    negatives: tuple[torch.Tensor, torch.Tensor],
    generator: torch.Generator,
) -> torch.Tensor:
    """ISWBC's penalty (mujoco/iswbc.py:76-88): one u ~ U(0, 1) per row mixes positive with negative and a
    shuffled negative with negative; the gradient of cost = log(1/(σ + ε₂) − 1 + ε₂) at these points, with
    respect to the network's input (z-scored s, a), is pulled to norm 1. Equal batch sizes per side."""
    x_pos = torch.cat([disc.z(positives[0]), positives[1]], -1)
    x_neg = torch.cat([disc.z(negatives[0]), negatives[1]], -1)
    n, b, _ = x_neg.shape
    u = torch.rand(n, b, 1, generator=generator)
    shuffled = x_neg.gather(1, torch.rand(n, b, generator=generator).argsort(1)[..., None].expand_as(x_neg))
    mixed = torch.cat([u * x_pos + (1 - u) * x_neg, u * shuffled + (1 - u) * x_neg], 1).detach()
    mixed.requires_grad_(True)
    cost = iswbc_cost(disc.net(mixed).squeeze(-1))
    (grad,) = torch.autograd.grad(cost.sum(), mixed, create_graph=True)
    return one_centred_penalty(grad)


@torch.no_grad()
def evaluate_discriminator(disc: Discriminator, expert: Rows, supp: Rows, all_rows: Rows) -> dict[str, float]:
    """Held-out accuracy on each side (d > 0.5 is 'expert'), the held-out L_disc (c = 1, the paper's
    "evaluation loss") and the mean |d − η̂|, averaged over models."""
    n = disc.net.n_models

    def d(rows: Rows) -> torch.Tensor:
        return disc(rows.obs.expand(n, -1, -1), rows.action.expand(n, -1, -1))

    d_expert, d_supp = d(expert), d(supp)
    return {
        "disc_acc_expert": float((d_expert > 0.5).float().mean()),
        "disc_acc_supp": float((d_supp < 0.5).float().mean()),
        "disc_loss_held_out": float(disc_loss(d_expert, d_supp).mean()),
        "mean_abs_d_minus_eta": float((d(all_rows) - all_rows.target).abs().mean()),
        "d_expert_mean": float(d_expert.mean()),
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
        if settings.loss.regularise:
            oo, ao, eta = draw(all_rows)
            parts.append((oo, ao))
        # one forward pass over every part of the minibatch: one larger matmul per layer is cheaper than three
        obs, act = torch.cat([p[0] for p in parts], 1), torch.cat([p[1] for p in parts], 1)
        if settings.loss.from_logits:
            logit = disc.logit(obs, act).split(b, dim=1)
            l_disc = disc_loss_logits(logit[0], logit[1], c)
        else:
            d = disc(obs, act).split(b, dim=1)
            l_disc = disc_loss(d[0], d[1], c)
        loss = l_disc
        lam = reg_lambda(step, settings.lambda_warm_steps) if settings.loss.regularise else 0.0
        if settings.loss.regularise:
            l_reg = reg_loss(d[2], eta)
            loss = loss + lam * l_reg
            sums["L_reg"] += l_reg.detach()
        if settings.loss.grad_penalty > 0:
            if settings.loss.penalty == "one_centred":
                gp = _interpolated_penalty(disc, (oe, ae), (os_, as_), generator)
            else:
                gp = _gradient_penalty(disc, torch.cat([oe, os_], 1), torch.cat([ae, as_], 1))
            loss = loss + settings.loss.grad_penalty * gp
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


@dataclass(frozen=True)
class FittedDiscriminator:
    disc: Discriminator
    log: list[dict[str, float]]
    d: np.ndarray  # (seeds, M) d(s, a) on every D_O row
    report: dict[str, float]  # weight_report


def fit_discriminator(
    data: OfflineData,
    density: DensityModel,
    method: str,
    loss: DiscLoss,
    cfg: DiscriminatorConfig,
    *,
    seeds: list[int],
    desc: str,
) -> FittedDiscriminator:
    """Train method's discriminator, one model per seed (seeded apart from its policy), on D_O's train rows."""
    cfg = loss.setup.apply(cfg)
    eta = density.eta.astype(np.float32)
    c = None
    if cfg.supp_weight == "density_ratio":
        c = np.minimum(np.exp(np.minimum(-density.log_ratio, 50.0)), cfg.supp_weight_max).astype(np.float32)
    train, held = ~density.holdout, density.holdout
    expert, supp = data.is_expert, ~data.is_expert
    rng = np.random.default_rng(0)

    def rows(mask: np.ndarray, target: np.ndarray | None = None, limit: int | None = None) -> Rows:
        idx = np.flatnonzero(mask)
        if limit is not None and len(idx) > limit:
            idx = np.sort(rng.choice(idx, limit, replace=False))
        return Rows.of(data.obs[idx], data.action[idx], None if target is None else target[idx])

    model_seeds = [episode_seed(s, f"discriminator/{method}", 0) for s in seeds]
    disc = Discriminator(
        n_models=len(model_seeds),
        obs_dim=data.obs.shape[1],
        act_dim=data.action.shape[1],
        hidden=cfg.hidden,
        seeds=model_seeds,
        obs_mean=density.obs_mean,
        obs_std=density.obs_std,
        clip=cfg.clip,
    )
    settings = DiscSettings(
        steps=cfg.steps,
        batch_size=cfg.batch_size,
        lr=cfg.lr,
        loss=loss,
        lambda_warm_steps=cfg.lambda_warm_steps,
        log_every=cfg.log_every,
    )
    held_out = (
        rows(held & expert, limit=MAX_EVAL_ROWS),
        rows(held & supp, limit=MAX_EVAL_ROWS),
        rows(held, eta, MAX_EVAL_ROWS),
    )
    log = train_discriminator(
        disc,
        expert=rows(train & expert),
        supp=rows(train & supp if loss.negatives == "supp" else train, c),
        all_rows=rows(train, eta),
        held_out=held_out,
        settings=settings,
        seed=seeds[0],
        desc=desc,
    )
    d = discriminator_output(disc, data.obs, data.action)
    report = weight_report(d, data.is_expert, train, held, floor=round(1.01 * cfg.clip, 12))
    return FittedDiscriminator(disc, log, d, report)


def weight_report(
    d: np.ndarray, is_expert: np.ndarray, train: np.ndarray, held: np.ndarray, floor: float = 0.0101
) -> dict[str, float]:
    """Where the weight mass sits (SPEC pitfall: concentration) and whether d memorised D_E; `floor`: d at
    most this is at the clip."""
    w = bc_weights(d[:, train])
    ess = w.sum(1) ** 2 / (w**2).sum(1)  # Kish effective sample size per model
    return {
        "effective_per_batch_64": float((64 * ess / w.shape[1]).mean()),
        "weight_mass_on_expert": float((w[:, is_expert[train]].sum(1) / w.sum(1)).mean()),
        "fraction_at_floor": float((d[:, train] <= floor).mean()),
        "d_expert_in_sample": float(d[:, train & is_expert].mean()),
        "d_expert_held_out": float(d[:, held & is_expert].mean()),
        "d_supp_in_sample": float(d[:, train & ~is_expert].mean()),
    }
