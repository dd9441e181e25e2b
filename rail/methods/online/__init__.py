"""The online methods: one module per method, found by its name (`rail-noutm` is `rail_noutm.py`).

Every method deploys an offline policy of its seed in the noisy env (RAIL's, unless it names another) beside
the offline RAIL discriminator; the run loop (`rail.online.run`) scores each state with κ, keeps the
update-time manager's count of shifted steps and records every step. A method module defines
- `DETECT`: whether κ < κ_TH flags a state as shifted (False: every step counts, so N_ds steps trigger);
- `learner(ctx: Context) -> Learner`: what learns from the run's own experience; a frozen method has none;
  a learner that is also an `EstimatorSpec` (it has `start`) starts each episode's filter, so it chooses what
  the policy acts on (`ccil-kalman-select`);
- optionally `START`: the offline method whose policy it deploys, with that policy's state estimator if it
  has one (the policy then sees the estimate, and so does the learner); `rail` where absent;
- optionally `ACT`: how it acts ("sample" | "mean" | "tempered"), where not `online.act` (a method whose
  policy does not learn acts as the offline evaluation does, with μ(s));
- if it has settings of its own, a `Settings` dataclass: params.yaml `online_methods: {NAME: {...}}` fills it,
  it reaches `learner` as `ctx.options`, and only this method's grid cells have it in their key.
Adding a method = adding a module here: no stage and no config change.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any, Literal, Protocol, get_args

import numpy as np

from rail.errors import RailError

# a = μ(s) + τ·σ(s)·ε, ε ~ N(0, I), with τ = 1 ("sample"), 0 ("mean") or `online.temperature` ("tempered")
Act = Literal["sample", "mean", "tempered"]

if TYPE_CHECKING:
    from rail.config import OnlineConfig
    from rail.data.offline import OfflineData
    from rail.methods.density import DensityModel
    from rail.models.kalman import KalmanSpec
    from rail.models.nets import Discriminator, GaussianPolicy


@dataclass(frozen=True)
class Context:
    """What a method's learner starts from: one seed's offline models and the data they were trained on."""

    cfg: OnlineConfig
    data: OfflineData
    density: DensityModel
    policy: GaussianPolicy  # one model, updated in place by the learner
    disc: Discriminator  # one model; d(s, a) of every step is recorded from it
    weights: np.ndarray  # the offline BC weights w of every D_O row
    seed: int  # the learner's random stream
    options: Any  # the method's own settings (None for a method without)
    estimator: KalmanSpec | None = None  # what the policy acts on (one seed's), from the START method

    @property
    def train_rows(self) -> np.ndarray:
        """D_O rows the offline models trained on (the held-out episodes stay out)."""
        return np.flatnonzero(~self.density.holdout)

    @property
    def expert_rows(self) -> np.ndarray:
        return np.flatnonzero(~self.density.holdout & self.data.is_expert)


@dataclass(frozen=True)
class Transition:
    """One step of the run as a learner sees it."""

    obs: np.ndarray  # what the policy saw: the noisy observation, or the estimator's estimate from it
    sampled_action: np.ndarray  # a ~ π(·|s) before clipping (what a policy gradient scores)
    action: np.ndarray  # the action applied, clipped to the action space
    kappa: float
    shifted: bool  # κ < κ_TH
    counted: bool  # the update-time manager counted this step (shifted, or every step without detection)
    triggered: bool  # N_ds counted steps in a row: the update-time manager asks for an update now
    reward: float
    next_obs: np.ndarray  # what the policy sees next (an estimate, as `obs`)
    terminated: bool
    truncated: bool


class Learner(Protocol):
    """Learns from the run's own experience; the run loop asks it after every step."""

    def observe(self, step: Transition) -> bool:
        """Keep what it learns from; True when it wants to update now."""
        ...

    def update(self) -> dict[str, Any]:
        """One update of the policy (and discriminator) in place; its record (the `/rail/update` fields
        after `global_step`: trigger, samples, the losses of what it trained before and after, gradient_steps;
        the run loop fills the others with NaN). No wall time."""
        ...


def method_names() -> list[str]:
    """Every online method module's name, without importing them."""
    return sorted(
        m.name.replace("_", "-") for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")
    )


def method_module(name: str) -> ModuleType:
    if name not in method_names():
        raise RailError(f"unknown online method {name!r}; expected one of {method_names()}")
    return importlib.import_module(f"{__name__}.{name.replace('-', '_')}")


DEFAULT_START = "rail"  # the offline method an online method deploys unless its module names another


def start_method(name: str) -> str:
    """The offline method whose policy (and estimator) the online method `name` deploys."""
    return getattr(method_module(name), "START", DEFAULT_START)


def act_of(name: str, default: Act) -> Act:
    """How the method's policy acts: its own `ACT`, else `default` (params.yaml `online.act`)."""
    act = getattr(method_module(name), "ACT", default)
    if act not in get_args(Act):
        raise RailError(f"online method {name!r}: ACT = {act!r}, not one of {get_args(Act)}")
    return act


def action_scale(act: Act, temperature: float) -> float:
    """τ, the scale of σ(s) in the action the policy takes."""
    return {"sample": 1.0, "mean": 0.0, "tempered": temperature}[act]


def is_frozen(name: str) -> bool:
    """Nothing learns in its runs: the baseline of every method that deploys the same policy."""
    return not hasattr(method_module(name), "learner")


def frozen_baseline(name: str, names: list[str]) -> str | None:
    """The frozen method among `names` that deploys the policy `name` deploys, acting as it acts where one
    does; a frozen method's own baseline is one that acts by `online.act` (None if there is none)."""

    def act(m: str) -> str | None:
        return getattr(method_module(m), "ACT", None)  # None: online.act

    frozen = [m for m in names if is_frozen(m) and start_method(m) == start_method(name) and m != name]
    if is_frozen(name):
        frozen = [m for m in frozen if act(m) is None]
    return min(frozen, key=lambda m: act(m) != act(name), default=None)


def settings_class(name: str) -> type | None:
    return getattr(method_module(name), "Settings", None)


def method_settings(name: str, methods: dict[str, dict[str, Any]]) -> Any:
    """The method's own settings from params.yaml's `online_methods` group (defaults where absent), or None."""
    from rail.config import from_dict

    cls = settings_class(name)
    return (
        None
        if cls is None
        else from_dict(cls, methods.get(name, {}), source="params.yaml", prefix=f"online_methods.{name}.")
    )
