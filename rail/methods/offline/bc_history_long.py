"""bc-history with a window of 16 steps instead of 8 (the window-length ablation)."""

from __future__ import annotations

from dataclasses import dataclass

from rail.methods.offline import bc_history

DISCRIMINATOR = None


@dataclass(frozen=True)
class Settings(bc_history.Settings):
    window: int = 16


fit = bc_history.fit
