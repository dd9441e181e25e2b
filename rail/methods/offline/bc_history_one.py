"""bc-history with one observation instead of a window: noise augmentation over the same σ range and no history (the window-length ablation)."""

from __future__ import annotations

from dataclasses import dataclass

from rail.methods.offline import bc_history

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings(bc_history.Settings):
    window: int = 1


fit = bc_history.fit
