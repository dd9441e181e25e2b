"""ISWBC (Li et al., NeurIPS 2023; liziniu/ISWBC, mujoco/iswbc.py): BC on D_O weighted by w = d/(1 − d) of a
discriminator of D_E against the union D_O = D_E ∪ D_S, so that w estimates p_E/p_O; no density-ratio
regulariser. Each choice against the reference: docs/baselines/iswbc.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from rail.config import DiscriminatorConfig, PolicyConfig, _check
from rail.methods.discriminator import DiscLoss, DiscSetup
from rail.methods.offline import Fitted, TrainingSet
from rail.methods.offline._clone import weighted_clone

DISCRIMINATOR = "iswbc"


@dataclass(frozen=True)
class Settings:
    """ISWBC's own discriminator and weighting (params.yaml `methods: {iswbc: {...}}`); the defaults are the
    reference's (run_iswbc_*.py, iswbc.py). The penalty coefficient is `discriminator.iswbc_grad_penalty`."""

    negatives: Literal["supp", "all"] = "all"  # the union D_E ∪ D_S (iswbc.py:75, run_*.py:104, 151)
    penalty: Literal["zero_centred", "one_centred"] = "one_centred"  # iswbc.py:76-88
    hidden: list[int] = field(default_factory=lambda: [256, 256])  # Critic: 2 × 256 ReLU (iswbc.py:15-24)
    lr: float = 3e-4  # --critic-lr (run_*.py:29)
    batch_size: int = 256  # per side (run_*.py:34, 150-151)
    # d in [clip, 1 − clip]: w ≥ clip/(1 − clip) ≈ 1e-3, the floor ε₂ = 1e-3 puts on w (iswbc.py:11, 96);
    # the loss is on logits (no clip) as in iswbc.py:89
    clip: float = 1e-3
    weighting: Literal["multiply", "normalize", "sample", "capped", "filter"] = "multiply"  # iswbc.py:104

    def __post_init__(self) -> None:
        _check(len(self.hidden) > 0 and min(self.hidden) >= 1, "hidden", "must list layer sizes >= 1")
        _check(self.lr > 0 and self.batch_size >= 1, "lr", "lr must be > 0 and batch_size >= 1")
        _check(0 < self.clip < 0.5, "clip", "must be in (0, 0.5)")


def discriminator_loss(cfg: DiscriminatorConfig, options: Settings | None) -> DiscLoss:
    s = options or Settings()
    return DiscLoss(
        regularise=False,
        grad_penalty=cfg.iswbc_grad_penalty,
        negatives=s.negatives,
        penalty=s.penalty,
        from_logits=True,
        setup=DiscSetup(hidden=list(s.hidden), lr=s.lr, batch_size=s.batch_size, clip=s.clip),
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
    # D_E enters BC only as part of the union, like every other row (iswbc.py:104-105)
    return weighted_clone(train, DISCRIMINATOR, weighting, cfg, seeds=seeds, desc=desc)
