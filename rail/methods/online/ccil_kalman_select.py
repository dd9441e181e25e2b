"""ccil-kalman-posterior-pair's policy and filter, choosing online how the policy acts (issue 15, beyond the paper).

Offline, acting on one drawn pair of the filter's posterior points beats acting on its estimate x̂ on Hopper
and loses to it on Walker2d and Ant (docs/kalman.md), and which one a new deployment needs is not known
without returns. κ tells them apart without any: in the frozen runs of both rules (10 seeds × 20 episodes,
`raw`), the rule whose episodes κ flags as shifted less often scored higher on 6–9 of 10 seeds, on both
envs and at both σ. So this deployment plays both rules in turn for `explore` episodes each, then each
episode the one whose episodes so far had the lower mean shifted fraction (κ < κ_TH, the update-time
manager's own signal). Nothing learns but the choice; it needs no label, state or σ.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from rail.config import _check
from rail.errors import RailError
from rail.methods.online import Context, Transition
from rail.models.kalman import KalmanEstimator, KalmanSpec, PosteriorPairs

START = "ccil-kalman-posterior-pair"
ACT = "mean"  # [decision] as ccil-kalman-posterior-pair-frozen, its frozen baseline
DETECT = True
RULES = ("estimate", "pair")  # the policy acts on x̂, or averages μ over one drawn posterior pair


@dataclass(frozen=True)
class Settings:
    explore: int = 2  # [decision] episodes per rule, alternating, before κ chooses (fixed before measuring)

    def __post_init__(self) -> None:
        _check(self.explore >= 1, "explore", "must be >= 1 (each rule needs an episode to be scored)")


class RuleChoice:
    """The learner, and the estimator the run starts each episode's filter from: the rule chosen so far."""

    def __init__(self, pair: KalmanSpec, explore: int) -> None:
        self.specs = (dataclasses.replace(pair, posterior_spread=0.0, posterior_pairs=0), pair)
        self.explore = explore
        self.shifted: list[list[float]] = [[] for _ in RULES]  # per rule, each episode's shifted fraction
        self.rule, self.steps, self.flagged = 0, 0, 0

    def start(self) -> KalmanEstimator | PosteriorPairs:
        return self.specs[self.rule].start()

    def observe(self, step: Transition) -> bool:
        self.steps += 1
        self.flagged += step.shifted
        return step.terminated or step.truncated

    def update(self) -> dict[str, Any]:
        self.shifted[self.rule].append(self.flagged / self.steps)
        episodes = sum(map(len, self.shifted))
        if episodes < self.explore * len(RULES):
            self.rule = episodes % len(RULES)
        else:  # the lowest mean shifted fraction; a tie goes to x̂
            self.rule = int(np.argmin([np.mean(s) for s in self.shifted]))
        record = {
            "trigger": "episode",
            "samples": self.steps,
            "gradient_steps": 0,
        }  # nothing trained: no losses
        self.steps = self.flagged = 0
        return record


def learner(ctx: Context) -> RuleChoice:
    spec = ctx.estimator
    if spec is None or spec.posterior_spread <= 0 or spec.posterior_pairs <= 0:
        raise RailError(
            f"ccil-kalman-select: it deploys {START}'s filter on drawn posterior pairs; "
            f"the deployed policy came with {'no filter' if spec is None else 'a filter without pairs'}"
        )
    return RuleChoice(spec, ctx.options.explore)
