"""RAIL offline: BC on D_O weighted by w = d/(1 − d) of the density-ratio-regularised discriminator.

Discriminator loss: L_disc + λ(t) · L_reg, L_reg = E_{D_O}[(d − η̂)²] (SPEC, offline 3).
"""

from __future__ import annotations

from rail.config import DiscriminatorConfig, PolicyConfig
from rail.methods.discriminator import DiscLoss
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import weighted_clone

DISCRIMINATOR = "rail"


def discriminator_loss(cfg: DiscriminatorConfig, options: None) -> DiscLoss:
    return DiscLoss(regularise=True, grad_penalty=0.0)


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: None, desc: str
) -> Fitted:
    return weighted_clone(train, DISCRIMINATOR, weighting, cfg, seeds=seeds, desc=desc)
