"""BC on all of D_O = D_E ∪ D_S, unweighted: what supplementary data does without a discriminator."""

from __future__ import annotations

from rail.config import PolicyConfig
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import clone

DISCRIMINATOR = None


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: None, desc: str
) -> Fitted:
    return clone(train, train.train, None, cfg, seeds=seeds, desc=desc)
