"""BC on D_E alone (the paper's BC column)."""

from __future__ import annotations

from rail.config import PolicyConfig
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import clone

DISCRIMINATOR = None


def fit(
    train: TrainingSet, cfg: PolicyConfig, *, seeds: list[int], weighting: str, options: None, desc: str
) -> Fitted:
    return clone(train, train.train & train.data.is_expert, None, cfg, seeds=seeds, desc=desc)
