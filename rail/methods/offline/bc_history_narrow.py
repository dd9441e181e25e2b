"""bc-history trained under σ ~ U[0, 0.1] instead of U[0, 0.25]: half the protocol's largest σ (the σ-range
ablation's middle point)."""

from __future__ import annotations

from dataclasses import dataclass

from rail.methods.offline import bc_history

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings(bc_history.Settings):
    sigma_max: float = 0.1


fit = bc_history.fit
