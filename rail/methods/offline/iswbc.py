"""ISWBC (Li et al.): BC on D_O weighted by w = d/(1 − d) of a discriminator with a gradient penalty,
no density-ratio regulariser."""

from __future__ import annotations

from rail.config import DiscriminatorConfig, PolicyConfig
from rail.methods.discriminator import DiscLoss
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import weighted_clone

DISCRIMINATOR = "iswbc"


def discriminator_loss(cfg: DiscriminatorConfig, options: None) -> DiscLoss:
    return DiscLoss(regularise=False, grad_penalty=cfg.iswbc_grad_penalty)


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: None, desc: str
) -> Fitted:
    return weighted_clone(train, DISCRIMINATOR, weighting, cfg, seeds=seeds, desc=desc)
