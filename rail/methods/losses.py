"""The offline objectives of SPEC.md as plain tensor functions (tested against hand-computed values).

Shapes: a leading model axis N (stacked seeds), then the batch: every loss returns one value per model.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from rail.errors import RailError


def eta_hat(log_p_expert: np.ndarray, log_p_supp: np.ndarray) -> np.ndarray:
    """η̂ = p_E / (p_E + p_S) = sigmoid(log p_E − log p_S), in float64 and never through exp(log p)."""
    diff = np.asarray(log_p_expert, np.float64) - np.asarray(log_p_supp, np.float64)
    out = np.empty_like(diff)
    pos = diff >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-diff[pos]))
    e = np.exp(diff[~pos])
    out[~pos] = e / (1.0 + e)
    return out


def reg_lambda(step: int, warm_steps: int = 10_000) -> float:
    """λ(t) = 1 for t ≤ warm_steps, then 1 / (1 + ln(t − warm_steps + 1)) (SPEC: 1/(1 + ln(t − 9999)))."""
    return 1.0 if step <= warm_steps else 1.0 / (1.0 + math.log(step - warm_steps + 1))


def disc_loss(
    d_expert: torch.Tensor, d_supp: torch.Tensor, c_supp: torch.Tensor | None = None
) -> torch.Tensor:
    """L_disc = E_{D_E}[−log d] + E_{D_S}[−c · log(1 − d)], per model; c = 1 when not given."""
    neg = -torch.log1p(-d_supp)
    if c_supp is not None:
        neg = c_supp * neg
    return -torch.log(d_expert).mean(-1) + neg.mean(-1)


def disc_loss_logits(
    logit_expert: torch.Tensor, logit_neg: torch.Tensor, c_neg: torch.Tensor | None = None
) -> torch.Tensor:
    """L_disc of unclipped d = sigmoid(logit), per model: E_pos[−log σ(l)] + E_neg[−c · log(1 − σ(l))], i.e.
    binary cross-entropy on logits (tfgan's minimax_discriminator_loss, as ISWBC trains it)."""
    neg = -F.logsigmoid(-logit_neg)
    if c_neg is not None:
        neg = c_neg * neg
    return -F.logsigmoid(logit_expert).mean(-1) + neg.mean(-1)


ISWBC_EPS2 = 1e-3  # ISWBC's smoothing of log(1/d − 1) (mujoco/iswbc.py:11)
FLOAT32_EPS = float(np.finfo(np.float32).eps)  # added to ISWBC's penalty gradient (mujoco/iswbc.py:10, 86)


def iswbc_cost(logit: torch.Tensor) -> torch.Tensor:
    """ISWBC's cost log(1/(σ(l) + ε₂) − 1 + ε₂) ≈ −l, bounded where σ saturates (mujoco/iswbc.py:85)."""
    return torch.log(1 / (torch.sigmoid(logit) + ISWBC_EPS2) - 1 + ISWBC_EPS2)


def one_centred_penalty(grad: torch.Tensor) -> torch.Tensor:
    """E[(‖g + ε‖ − 1)²] over the rows of a gradient (N, B, D), per model (mujoco/iswbc.py:86-88)."""
    return ((grad + FLOAT32_EPS).norm(dim=-1) - 1).pow(2).mean(-1)


def reg_loss(d_all: torch.Tensor, eta_all: torch.Tensor) -> torch.Tensor:
    """L_reg = E_{D_O}[(d − η̂)²], per model."""
    return ((d_all - eta_all) ** 2).mean(-1)


def bc_weights(d: np.ndarray) -> np.ndarray:
    """w = d / (1 − d), from a clipped discriminator output (so w lies in [1/99, 99])."""
    d = np.asarray(d, np.float64)
    return d / (1.0 - d)


def sampling_weights(w: np.ndarray, weighting: str, *, cap: float, filter_d: float) -> np.ndarray:
    """What BC minibatches are drawn in proportion to, per model (rows of w): w itself for `sample` (the paper)
    and the two options: min(w, cap) for `capped`, and for `filter` 1 on the rows the discriminator accepts
    (d > filter_d, i.e. w > filter_d/(1 − filter_d)) and 0 elsewhere."""
    if weighting == "capped":
        return np.minimum(w, cap)
    if weighting == "filter":
        accepted = (w > filter_d / (1.0 - filter_d)).astype(np.float64)
        if not accepted.any(axis=-1).all():
            raise RailError(
                f"policy.filter_d = {filter_d}: some seed's discriminator accepts no row (d > filter_d); lower it"
            )
        return accepted
    return w


def weighted_nll(nll: torch.Tensor, w: torch.Tensor | None, mode: str) -> torch.Tensor:
    """The weighted BC loss of a minibatch, per model.

    multiply: mean(w · nll), the loss as written; normalize: w divided by its minibatch mean;
    sample (or no weights): mean(nll), the minibatch having been drawn ∝ w.
    """
    if w is None or mode == "sample":
        return nll.mean(-1)
    if mode == "multiply":
        return (w * nll).mean(-1)
    if mode == "normalize":
        return (w / w.mean(-1, keepdim=True) * nll).mean(-1)
    raise ValueError(f"unknown weighting {mode!r}")
