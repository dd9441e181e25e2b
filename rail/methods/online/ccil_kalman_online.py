"""ccil-kalman deployed with its filter's process model learning from the run (issue 15, beyond the paper).

The filter's learned model Δ̂(s, a) was fit on D_O's clean transitions; the hypothesis was that the deployed
policy visits states D_O covers thinly, where Δ̂ errs (measured since: it errs there as on D_O's held-out rows,
and this update makes it 3.5× worse on the run's true transitions; docs/kalman.md). After every
episode the model takes `steps` Adam steps on batches drawn `online_share` from the run's own transitions
(filter estimate, action) → next estimate, the rest from D_O's clean ones (which keep it where it was right).
The target is self-supervised: no state, no label, no σ is given. It is the posterior x̂_{t+1}, not the noisy
observation y_{t+1}: x̂_{t+1} = x̂⁻ + K (y_{t+1} − x̂⁻), so each step moves Δ̂ by K·(innovation), trusting the
observation as much as the filter does; the raw observation as target (K = 1) made the model worse in a probe
(docs/kalman.md). The policy does not change. A new filter starts each episode with the updated model.
Measured (Hopper, 10 seeds × 20 episodes): +1.7 / +1.0 over ccil-kalman-frozen at σ = 0.1 / 0.2, within noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from rail.config import _check
from rail.errors import RailError
from rail.methods.online import Context, Transition
from rail.models.dynamics import DynamicsModel

START = "ccil-kalman"
ACT = "mean"  # [decision] its policy does not learn: it acts as ccil-kalman's offline evaluation does, with μ(s)
DETECT = True  # κ is recorded as for every method; the updates follow episodes, not shifted steps


@dataclass(frozen=True)
class Settings:
    steps: int = 500  # [decision] Adam steps per update, one per episode (tuning: 200 < 500 ≈ 1000)
    lr: float = 3.0e-5  # [decision] tuning episodes: 1e-4 drifted, 3e-5 helped at σ = 0.1 and 0.2
    batch_size: int = 256
    online_share: float = 0.5  # [decision] share of each batch from the run; the rest from D_O

    def __post_init__(self) -> None:
        _check(self.steps >= 1 and self.batch_size >= 1, "steps", "steps and batch_size must be >= 1")
        _check(self.lr > 0, "lr", "must be > 0")
        _check(0 < self.online_share <= 1, "online_share", "must be in (0, 1]")


class ProcessModelLearner:
    """Keeps the run's (estimate, action, next estimate) and fits the filter's model on them after each
    episode, in place (the estimator the run starts each episode from holds the same model)."""

    def __init__(
        self, model: DynamicsModel, clean: tuple[np.ndarray, ...], settings: Settings, seed: int
    ) -> None:
        self.model, self.settings = model, settings
        self.clean = tuple(torch.as_tensor(x, dtype=torch.float32) for x in clean)
        self.run: list[list[np.ndarray]] = [[], [], []]
        self.optimiser = torch.optim.Adam(model.net.parameters(), lr=settings.lr)
        self.generator = torch.Generator().manual_seed(seed)

    def observe(self, step: Transition) -> bool:
        for rows, x in zip(self.run, (step.obs, step.action, step.next_obs), strict=True):
            rows.append(x)
        return step.terminated or step.truncated

    def _loss(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """The model's own objective (mean squared error of the normalised Δ), on the dims it predicts."""
        y = self.model.target(s[None], s_next[None])
        return (((self.model(s[None], a[None]) - y) ** 2) * self.model.mask).mean()

    def update(self) -> dict[str, Any]:
        s = self.settings
        run = tuple(torch.as_tensor(np.array(rows), dtype=torch.float32) for rows in self.run)
        n = len(run[0])
        probe = torch.randint(n, (min(n, 1024),), generator=self.generator)
        with torch.no_grad():
            before = float(self._loss(*(x[probe] for x in run)))
        n_run = max(1, round(s.batch_size * s.online_share))
        for _ in range(s.steps):
            i = torch.randint(n, (n_run,), generator=self.generator)
            j = torch.randint(len(self.clean[0]), (s.batch_size - n_run,), generator=self.generator)
            loss = self._loss(*(torch.cat([x[i], c[j]]) for x, c in zip(run, self.clean, strict=True)))
            self.optimiser.zero_grad(set_to_none=True)
            loss.backward()
            self.optimiser.step()
        with torch.no_grad():
            after = float(self._loss(*(x[probe] for x in run)))
        if not np.isfinite(after):
            raise RailError("ccil-kalman-online: the process model's loss became NaN/inf (lower its lr)")
        return {  # neither the discriminator nor the policy changes: their losses stay NaN
            "trigger": "episode",
            "samples": n,
            "model_loss_before": before,
            "model_loss_after": after,
            "gradient_steps": s.steps,
        }


def learner(ctx: Context) -> ProcessModelLearner:
    if ctx.estimator is None or ctx.estimator.dynamics is None:
        raise RailError(
            "ccil-kalman-online's learner: the deployed policy came without a learned filter model"
        )
    rows = ctx.train_rows
    clean = (ctx.data.obs[rows], ctx.data.action[rows], ctx.data.next_obs[rows])
    return ProcessModelLearner(ctx.estimator.dynamics, clean, ctx.options, ctx.seed)
