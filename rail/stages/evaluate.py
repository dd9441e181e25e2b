"""`rail evaluate`: one method's policies x σ x noise space, fixed evaluation seeds; returns to JSON."""

from __future__ import annotations

import json
import time

import numpy as np

from rail.config import Params
from rail.errors import RailError
from rail.evaluation import evaluate_protocol
from rail.io import atomic_path
from rail.methods.density import DensityModel
from rail.models.estimators import ESTIMATOR_FILE, check_policy_input, load_estimator
from rail.models.nets import load_model
from rail.paths import density_dir, evaluation_file, policy_dir


def run_evaluate(params: Params, env_id: str, method: str) -> str:
    start = time.monotonic()
    cfg = params.evaluate
    density = DensityModel.load(density_dir(env_id) / "density.npz")
    path = policy_dir(env_id, method) / "model.pt"
    policy = load_model(path)  # its input's dims are checked against what it acts on, below
    if policy.extra.get("fingerprint") != density.fingerprint:
        raise RailError(
            f"{path}: trained on other demonstrations than the density model (stale); rerun `dvc repro`"
        )
    estimator, obs_dim = None, len(density.obs_std)
    if (estimator_path := path.with_name(ESTIMATOR_FILE)).is_file():  # the policy acts on its estimates
        act_dim = policy.kwargs["act_dim"]
        estimator = load_estimator(
            estimator_path, obs_dim=obs_dim, act_dim=act_dim, seeds=policy.kwargs["seeds"]
        )
    check_policy_input(path, policy.kwargs["obs_dim"], estimator, obs_dim)
    results = evaluate_protocol(policy, env_id, cfg, density.obs_std, desc=method, estimator=estimator)
    out = evaluation_file(env_id, method)
    with atomic_path(out) as tmp:
        tmp.write_text(
            json.dumps({"env_id": env_id, "method": method, "seeds": list(params.seeds), "results": results})
            + "\n"
        )
    first = results[cfg.noise_spaces[0]]
    cells = " ".join(f"{k.split('=')[1]}:{np.mean(v['scores']):.0f}" for k, v in first.items())
    return (
        f"evaluate {env_id} {method}: D4RL score ({cfg.noise_spaces[0]} noise, σ:score) {cells} | "
        f"{time.monotonic() - start:.0f} s -> {out}"
    )
