"""`rail online`: one lifelong run (env × method × σ × seed) from the offline RAIL policy and discriminator,
recorded to `logs/online/<env>/<method>/sigma-<σ>/seed-<k>.{mcap,rrd}`; per-episode results to `data/online/`.

Logs are written under `.partial` names and renamed when the run ends; a crashed run leaves its partial MCAP,
readable up to its last finished episode, and never replaces an earlier complete log (the next run of the
stage deletes it). Wall times go to `logs/timing/online/` only, so identical runs write identical outputs.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rail.config import OnlineConfig, Params
from rail.data.offline import OfflineData, load_offline
from rail.envs import ObservationNoise, make_env
from rail.errors import RailError
from rail.evaluation import EstimatorSpec
from rail.io import atomic_path
from rail.methods.density import DensityModel
from rail.methods.online import (
    DEFAULT_START,
    Context,
    act_of,
    action_scale,
    is_frozen,
    method_module,
    method_settings,
)
from rail.models.nets import Discriminator, GaussianPolicy, load_model, select_model
from rail.online.run import RunResult, RunSpec, run_episodes
from rail.online.shift import ShiftScorer, UpdateTimeManager
from rail.paths import (
    demos_dir,
    density_dir,
    discriminator_dir,
    online_log,
    online_result,
    online_timing,
    policy_dir,
)
from rail.stages.policy import load_weights
from rail.telemetry.mcap_log import McapRunWriter, start_time_ns
from rail.telemetry.recorder import RunTelemetry
from rail.telemetry.rerun_log import RerunRunWriter
from rail.telemetry.robot import RobotModel

if TYPE_CHECKING:
    from rail.models.kalman import KalmanSpec


@dataclass(frozen=True)
class Run:
    """One online run's coordinates; `threshold` and `episodes` may differ from params (the κ sweep)."""

    env_id: str
    method: str
    sigma: float
    seed: int
    threshold: float
    episodes: int


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _offline_model(path: Path, data: OfflineData, params: Params, run: Run) -> Any:
    """The stacked offline network at `path`, refused unless it was trained on these demonstrations (another
    env's or stale ones have another fingerprint) for params.yaml's seeds, among which is the run's."""
    model = load_model(path, obs_dim=data.obs.shape[1], act_dim=data.action.shape[1])
    if model.extra.get("fingerprint") != data.fingerprint:
        raise RailError(
            f"{path}: trained on other demonstrations (another env's, or stale); rerun `dvc repro`"
        )
    seeds = model.kwargs["seeds"]
    if run.seed not in params.seeds or len(seeds) != len(params.seeds):
        raise RailError(
            f"{path}: holds {len(seeds)} seeds' models for params.yaml 'seeds' = {params.seeds}; seed "
            f"{run.seed} must be among them (rerun `dvc repro`)"
        )
    return model


def prepare(params: Params, run: Run) -> tuple[RunSpec, dict[str, dict[str, str]]]:
    """Everything a run needs, from the offline outputs; and the MCAP metadata that identifies them."""
    cfg = params.online
    data = load_offline(demos_dir(run.env_id), run.env_id)
    density_path = density_dir(run.env_id) / "density.npz"
    density = DensityModel.load(density_path)
    density.check(data, density_path)
    policy_path = policy_dir(run.env_id, DEFAULT_START) / "model.pt"
    disc_path = discriminator_dir(run.env_id, DEFAULT_START) / "model.pt"
    stacked_policy, stacked_disc = (
        _offline_model(path, data, params, run) for path in (policy_path, disc_path)
    )
    k = params.seeds.index(run.seed)
    weights = load_weights(run.env_id, DEFAULT_START, data.fingerprint, len(params.seeds))[k]
    options = method_settings(run.method, params.online_methods)
    spec = build_run(
        cfg,
        run,
        data,
        density,
        select_model(stacked_policy, k),
        select_model(stacked_disc, k),
        weights,
        options,
    )
    metadata = {
        "run": {
            "env_id": run.env_id,
            "method": run.method,
            "sigma": str(run.sigma),
            "seed": str(run.seed),
            "kappa_threshold": str(run.threshold),
            "episodes": str(run.episodes),
            "recording_id": f"{run.env_id}/{run.method}/sigma-{run.sigma}/seed-{run.seed}",
        },
        "params": {"online": json.dumps(asdict(cfg))},
        "upstream": {
            "demos_fingerprint": data.fingerprint,
            "density_sha256": _sha256(density_path),
            "policy_sha256": _sha256(policy_path),
            "discriminator_sha256": _sha256(disc_path),
        },
    }
    return spec, metadata


def build_run(
    cfg: OnlineConfig,
    run: Run,
    data: OfflineData,
    density: DensityModel,
    policy: GaussianPolicy,
    disc: Discriminator,
    weights: np.ndarray,
    options: Any,
    estimator: KalmanSpec | None = None,
) -> RunSpec:
    """A run from one seed's offline policy and discriminator (single models) and its BC weights on D_O;
    `options`: the method's own settings (`online_methods`); `estimator`: what the policy acts on, if any."""
    act_scale = action_scale(act_of(run.method, cfg.act), cfg.temperature)
    if estimator is not None and estimator.posterior_spread > 0 and act_scale != 0:
        raise RailError(
            f"{run.method}: its policy acts with the mean action over a filter's posterior points, and its "
            f'actions are drawn (scale {act_scale}): give the method ACT = "mean"'
        )
    method = method_module(run.method)
    ctx = Context(
        cfg,
        data,
        density,
        policy,
        disc,
        weights,
        seed=cfg.seed + run.seed,
        options=options,
        estimator=estimator,
    )
    env = ObservationNoise(
        make_env(run.env_id), sigma=run.sigma, space=cfg.noise_space, obs_std=density.obs_std
    )
    scorer = ShiftScorer(
        gmm_expert=density.gmm_expert,
        gmm_supp=density.gmm_supp,
        table_expert=density.table_expert,
        table_supp=density.table_supp,
        obs_mean=density.obs_mean,
        obs_std=density.obs_std,
        combine=cfg.kappa_combine,
    )
    learner = None if is_frozen(run.method) else method.learner(ctx)
    return RunSpec(
        env=env,
        policy=policy,
        disc=disc,
        scorer=scorer,
        utm=UpdateTimeManager(cfg.n_ds, run.threshold, detect=method.DETECT),
        learner=learner,
        episodes=run.episodes,
        seed=cfg.seed,
        action_seed=int(np.random.SeedSequence([cfg.seed, run.seed]).generate_state(1)[0]),
        act_scale=act_scale,
        env_id=run.env_id,
        # a learner that starts each episode's filter itself (it chooses how the policy acts) is the estimator
        estimator=learner if isinstance(learner, EstimatorSpec) else estimator,
    )


def summarise(episodes: list[dict[str, Any]]) -> dict[str, float]:
    """Deterministic per-run numbers (no wall time: they are versioned)."""
    returns = np.array([e["return"] for e in episodes])
    steps = np.array([e["steps"] for e in episodes])
    return {
        "return_mean": float(returns.mean()),
        "score_mean": float(np.mean([e["score"] for e in episodes])),
        "return_last_half": float(returns[len(returns) // 2 :].mean()),
        "shifted_fraction": float(sum(e["shifted_fraction"] * e["steps"] for e in episodes) / steps.sum()),
        "updates": int(sum(e["updates"] for e in episodes)),
        "gradient_steps": int(sum(e["gradient_steps"] for e in episodes)),
        "steps": int(steps.sum()),
    }


def record_run(
    spec: RunSpec, run: Run, metadata: dict[str, dict[str, str]], mcap: Path, rrd: Path
) -> RunResult:
    """Play the run into `mcap` and `rrd`; on failure both stay as they are (the MCAP whole episodes)."""
    model = spec.env.unwrapped.model  # type: ignore[attr-defined]
    with mcap.open("wb") as fh:
        telemetry = RunTelemetry(
            McapRunWriter(
                fh,
                metadata,
                obs_dim=spec.env.observation_space.shape[0],  # type: ignore[index]
                act_dim=spec.env.action_space.shape[0],  # type: ignore[index]
                nq=model.nq,
                start_ns=start_time_ns(),
            ),
            RerunRunWriter(
                rrd, RobotModel(model), threshold=run.threshold, recording_id=metadata["run"]["recording_id"]
            ),
            dt=float(spec.env.unwrapped.dt),  # type: ignore[attr-defined]
        )
        try:
            result = run_episodes(
                spec, telemetry, desc=f"online {run.env_id} {run.method} σ={run.sigma} seed {run.seed}"
            )
        except BaseException as exc:
            telemetry.rerun.close()
            raise RailError(
                f"online run stopped ({type(exc).__name__}: {exc}); {mcap} holds every episode that "
                "finished (`rail audit` reads it)"
            ) from exc
        telemetry.close()
    return result


def run_online(params: Params, env_id: str, method: str, sigma: float, seed: int) -> str:
    start = time.monotonic()
    cfg = params.online
    mcap_path, rrd_path = (online_log(env_id, method, sigma, seed, s) for s in (".mcap", ".rrd"))
    partial = {p: p.with_suffix(f".partial{p.suffix}") for p in (mcap_path, rrd_path)}
    for stale in partial.values():  # left by a run that was killed: never mistaken for this one
        stale.unlink(missing_ok=True)
    run = Run(env_id, method, sigma, seed, cfg.kappa_threshold, cfg.episodes)
    spec, metadata = prepare(params, run)
    mcap_path.parent.mkdir(parents=True, exist_ok=True)
    result = record_run(spec, run, metadata, partial[mcap_path], partial[rrd_path])
    for final, tmp in partial.items():
        os.replace(tmp, final)
    summary = {"run": metadata["run"], "summary": summarise(result.episodes), "episodes": result.episodes}
    out = online_result(env_id, method, sigma, seed)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
    seconds = time.monotonic() - start
    timing = online_timing(env_id, method, sigma, seed)
    with atomic_path(timing) as tmp:
        tmp.write_text(
            json.dumps(
                {
                    "run": metadata["run"],
                    "seconds": seconds,
                    "update_seconds": sum(result.update_seconds),
                    "updates": result.update_seconds,
                },
                indent=1,
            )
            + "\n"
        )
    s = summary["summary"]
    return (
        f"online {env_id} {method} σ={sigma} seed {seed}: {cfg.episodes} episodes, return mean "
        f"{s['return_mean']:.0f} (D4RL {s['score_mean']:.1f}, last half {s['return_last_half']:.0f}) | "
        f"shifted {100 * s['shifted_fraction']:.0f}% of steps | {s['updates']} updates, "
        f"{sum(result.update_seconds):.1f} s | {seconds:.0f} s -> {mcap_path}, {rrd_path.name}, {timing}"
    )
