"""The offline methods: one module per method, found by its name (`bc-expert` is `bc_expert.py`).

A method module defines
- `DISCRIMINATOR`: the name of the method whose discriminator gives its BC weights, or None;
- `fit(train, cfg, *, seeds, weighting, options, desc) -> Fitted`: the stack of policies, one per seed;
- if it trains a discriminator for the `discriminator` stage, `discriminator_loss(cfg, options) -> DiscLoss`;
- if it learns from a dynamics model, `dynamics_settings(options, env_id, where) -> DynamicsSettings`: the
  grid trains that model once per data set, seeds and settings, and hands it over in `TrainingSet.dynamics`;
- if its policy acts on an estimate of the state rather than on the observation, `Fitted.estimator`: the
  evaluation (and the policy stage's `estimator.pt`) carry it; if that estimator is a Kalman filter,
  `filter_dynamics_settings(options) -> DynamicsSettings`: the grid trains its process model once per data
  set, seeds and settings (for every method with the same filter) and hands it over in
  `TrainingSet.filter_dynamics`;
- if it has settings of its own, a `Settings` dataclass: params.yaml `methods: {NAME: {...}}` fills it, it
  reaches `fit` and `discriminator_loss` as `options`, and only this method's grid cells (offline and
  discriminator) have it in their key; a `weighting` field there stands in for `policy.weighting`.
`NAME-WEIGHTING` (e.g. `rail-filter`) is method NAME with another weighting of its discriminator's w.
Adding a method = adding a module here: no stage and no config change.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from rail.data.offline import OfflineData
from rail.errors import RailError
from rail.methods.density import DensityModel
from rail.models.nets import GaussianPolicy

WEIGHTINGS = ("multiply", "normalize", "sample", "capped", "filter")


@dataclass(frozen=True)
class TrainingSet:
    """What every offline method trains on: D_O, its density model, and the discriminators' d on every row."""

    data: OfflineData
    density: DensityModel
    d: dict[str, np.ndarray] = field(default_factory=dict)  # discriminator name -> (seeds, M) d
    dynamics: Any = (
        None  # a learned dynamics model (seeds stacked) the caller shares, else a method fits its own
    )
    filter_dynamics: Any = None  # the same for the process model of a method's Kalman estimator

    @property
    def train(self) -> np.ndarray:
        """Rows the models train on (the held-out episodes are for measurement)."""
        return ~self.density.holdout


@dataclass(frozen=True)
class Fitted:
    policy: GaussianPolicy
    log: list[dict[str, float]]
    rows: int  # training rows
    weighting: str | None  # how w entered BC, None for unweighted BC
    extra: dict[str, Any] = field(default_factory=dict)  # what else the method measured (e.g. its dynamics)
    estimator: Any = None  # what the policy acts on instead of the noisy observation (a KalmanSpec), or None


def method_names() -> list[str]:
    """Every method module's name, without importing them."""
    return sorted(
        m.name.replace("_", "-") for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")
    )


def split_method(name: str) -> tuple[str, str | None]:
    """`rail-multiply` -> ("rail", "multiply"); a plain name uses the configured weighting."""
    for weighting in WEIGHTINGS:
        if name.endswith(f"-{weighting}"):
            return name[: -len(weighting) - 1], weighting
    return name, None


def method_module(name: str) -> ModuleType:
    """The module of method `name` (a `NAME-WEIGHTING` row resolves to NAME's)."""
    base, _ = split_method(name)
    if base not in method_names():
        raise RailError(f"unknown offline method {name!r}; expected one of {method_names()}")
    return importlib.import_module(f"{__name__}.{base.replace('-', '_')}")


def needs_discriminator(name: str) -> str | None:
    return method_module(name).DISCRIMINATOR


def trains_discriminator(name: str) -> bool:
    return hasattr(method_module(name), "discriminator_loss")


def needs_dynamics(name: str, options: Any, env_id: str) -> Any:
    """The DynamicsSettings of the model method `name` learns from on `env_id`, or None."""
    module = method_module(name)
    return module.dynamics_settings(options, env_id, name) if hasattr(module, "dynamics_settings") else None


def needs_filter_dynamics(name: str, options: Any) -> Any:
    """The DynamicsSettings of the process model of method `name`'s Kalman estimator, or None."""
    module = method_module(name)
    return module.filter_dynamics_settings(options) if hasattr(module, "filter_dynamics_settings") else None


def settings_class(name: str) -> type | None:
    return getattr(method_module(name), "Settings", None)


def method_settings(name: str, methods: dict[str, dict[str, Any]]) -> Any:
    """The method's own settings from params.yaml's `methods` group (defaults where absent), or None."""
    from rail.config import from_dict

    cls = settings_class(name)
    base, _ = split_method(name)
    return (
        None
        if cls is None
        else from_dict(cls, methods.get(base, {}), source="params.yaml", prefix=f"methods.{base}.")
    )


def fit(name: str, train: TrainingSet, cfg: Any, *, seeds: list[int], options: Any, desc: str) -> Fitted:
    """Train method `name` (cfg: the `policy` group; options: its own settings) on `train`, seeds stacked."""
    _, weighting = split_method(name)
    module = method_module(name)
    # a NAME-WEIGHTING row's weighting, else the method's own (its Settings), else the policy group's
    weighting = weighting or getattr(options, "weighting", None) or cfg.weighting
    return module.fit(train, cfg, seeds=seeds, weighting=weighting, options=options, desc=desc)
