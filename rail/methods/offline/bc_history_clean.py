"""bc-history with no training noise: the window alone, without the σ range (the σ-range ablation)."""

from __future__ import annotations

from dataclasses import dataclass

from rail.methods.offline import bc_history

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings(bc_history.Settings):
    sigma_max: float = 0.0


fit = bc_history.fit
