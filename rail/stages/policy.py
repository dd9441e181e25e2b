"""`rail policy`: one offline method's policies (a module of `rail.methods.offline`), seeds stacked."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from rail.config import Params
from rail.data.offline import OfflineData, load_offline
from rail.errors import RailError
from rail.io import atomic_dir
from rail.methods.density import DensityModel
from rail.methods.losses import bc_weights
from rail.methods.offline import TrainingSet, fit, method_settings, needs_discriminator, needs_dynamics
from rail.models.dynamics import DynamicsModel, load_dynamics, settings_key
from rail.models.estimators import ESTIMATOR_FILE, save_estimator
from rail.models.nets import save_model
from rail.paths import demos_dir, density_dir, discriminator_dir, dynamics_dir, policy_dir
from rail.telemetry.tables import write_tsv


def load_weights(env_id: str, method: str, fingerprint: str, n_models: int) -> np.ndarray:
    """w = d/(1 − d) of every D_O row, per seed, from the method's trained discriminator."""
    return bc_weights(load_d(env_id, method, fingerprint, n_models))


def load_d(env_id: str, method: str, fingerprint: str, n_models: int) -> np.ndarray:
    """d(s, a) of every D_O row, per seed, from the method's trained discriminator."""
    path = discriminator_dir(env_id, method) / "weights.npz"
    try:
        z = np.load(path)
    except FileNotFoundError:
        raise RailError(
            f"{path}: not found; run the discriminator stage first (`dvc repro discriminator`)"
        ) from None
    if str(z["fingerprint"]) != fingerprint:
        raise RailError(f"{path}: built from other demonstrations (stale); rerun `dvc repro`")
    if z["d"].shape[0] != n_models:
        raise RailError(
            f"{path}: has {z['d'].shape[0]} seeds, params.yaml field 'seeds' lists {n_models}; rerun "
            "`dvc repro`"
        )
    return z["d"]


def load_shared_dynamics(params: Params, env_id: str, method: str, data: OfflineData) -> DynamicsModel | None:
    """The dynamics stage's model for `method`'s dynamics settings, or None when it learns from none."""
    settings = needs_dynamics(method, method_settings(method, params.methods), env_id)
    if settings is None:
        return None
    path = dynamics_dir(env_id) / settings_key(settings) / "model.pt"
    if not path.is_file():
        raise RailError(
            f"{path}: not found (no model with the dynamics settings of {method}); run the dynamics stage "
            "first (`dvc repro dynamics`)"
        )
    model = load_dynamics(
        path, obs_dim=data.obs.shape[1], act_dim=data.action.shape[1], seeds=list(params.seeds)
    )
    if model.extra["fingerprint"] != data.fingerprint:
        raise RailError(f"{path}: built from other demonstrations (stale); rerun `dvc repro dynamics`")
    return model


def offline_set(env_id: str) -> TrainingSet:
    """D_O and its density model, from the demos and density stages."""
    data = load_offline(demos_dir(env_id), env_id)
    density_path = density_dir(env_id) / "density.npz"
    density = DensityModel.load(density_path)
    density.check(data, density_path)
    return TrainingSet(data, density)


def training_set(params: Params, env_id: str, method: str) -> TrainingSet:
    """D_O, its density model, and the d of the discriminator and the dynamics model `method` needs, from the
    stages' outputs."""
    base = offline_set(env_id)
    data = base.data
    d = {}
    if (name := needs_discriminator(method)) is not None:
        d[name] = load_d(env_id, name, data.fingerprint, len(params.seeds))
    return dataclasses.replace(base, d=d, dynamics=load_shared_dynamics(params, env_id, method, data))


def run_policy(params: Params, env_id: str, method: str) -> str:
    start = time.monotonic()
    cfg = params.policy
    train = training_set(params, env_id, method)
    options = method_settings(method, params.methods)
    fitted = fit(
        method, train, cfg, seeds=list(params.seeds), options=options, desc=f"policy {env_id} {method}"
    )
    seconds = time.monotonic() - start
    out = policy_dir(env_id, method)
    fingerprint = train.data.fingerprint
    with atomic_dir(out) as work:
        extra = {"method": method, "weighting": fitted.weighting or cfg.weighting, "fingerprint": fingerprint}
        save_model(work / "model.pt", fitted.policy, extra)
        if fitted.estimator is not None:
            save_estimator(work / ESTIMATOR_FILE, fitted.estimator)
        write_tsv(work / "log.tsv", fitted.log)
        summary = {
            "env_id": env_id,
            "method": method,
            "weighting": fitted.weighting,
            "rows": fitted.rows,
            "seeds": list(params.seeds),
            "steps": cfg.steps,
            "final": fitted.log[-1],
        }
        (work / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return (
        f"policy {env_id} {method}: {len(params.seeds)} seeds x {cfg.steps} steps on {fitted.rows:,} rows"
        f"{f' ({fitted.weighting} weights)' if fitted.weighting else ''} | final NLL {fitted.log[-1]['loss']:.2f}"
        f" | {seconds:.0f} s ({cfg.steps * len(params.seeds) / seconds:.0f} updates/s) -> {out}"
    )
