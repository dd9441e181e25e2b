"""`rail online-report`: every online run aggregated into metrics/online.json, reports/online.md and curves.

Both are byte-identical for the same inputs: the update wall time (logs/timing, when the runs left it) is
printed only.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from rail.config import Params
from rail.errors import RailError
from rail.io import atomic_path
from rail.paths import kappa_sweep_file, online_result, online_timing
from rail.telemetry.plots import return_curves
from rail.telemetry.tables import markdown_table


def _load(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RailError(f"{path}: not found; run the online stages first (`dvc repro online`)") from None


def cell(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean over seeds of each run's per-episode means; std across the seeds' means."""
    returns = np.array([[e["return"] for e in r["episodes"]] for r in runs])
    scores = np.array([[e["score"] for e in r["episodes"]] for r in runs])
    s = [r["summary"] for r in runs]
    return {
        "return_mean": float(returns.mean()),
        "return_std": float(returns.mean(axis=1).std()),
        "score_mean": float(scores.mean()),
        "score_std": float(scores.mean(axis=1).std()),
        "return_last_half": float(np.mean([x["return_last_half"] for x in s])),
        "shifted_fraction": float(np.mean([x["shifted_fraction"] for x in s])),
        "updates": float(np.mean([x["updates"] for x in s])),
        "gradient_steps": float(np.mean([x["gradient_steps"] for x in s])),
        "n_seeds": len(runs),
        "n_episodes": int(returns.shape[1]),
    }


def update_seconds(env_id: str, method: str, sigma: float, seeds: list[int]) -> float | None:
    """Mean update wall time per run from the timing files, None unless every seed left one."""
    paths = [online_timing(env_id, method, sigma, seed) for seed in seeds]
    if not all(p.exists() for p in paths):
        return None
    return float(np.mean([json.loads(p.read_text())["update_seconds"] for p in paths]))


def run_online_report(params: Params) -> str:
    cfg = params.online
    metrics: dict[str, Any] = {}
    acts = {"sample": "sampled from π", "mean": "μ(s)", "tempered": f"μ(s) + {cfg.temperature}·σ(s)·ε"}
    lines = [
        "# Online adaptation\n\n",
        f"Lifelong runs of {cfg.episodes} episodes from the offline RAIL policy ({cfg.noise_space} noise, "
        f"κ_TH = {cfg.kappa_threshold}, N_ds = {cfg.n_ds}, {cfg.disc_steps}+{cfg.policy_steps} gradient steps per "
        f"update, actions {acts[cfg.act]} unless a method acts otherwise). Return and D4RL score: mean over "
        "seeds of each run's mean over its episodes (± std across seeds); updates and gradient steps per run "
        "(update wall time: `rail online-report` prints it from logs/timing).\n",
    ]
    timings = []
    for env_id in params.envs:
        metrics[env_id], curves = {m: {} for m in cfg.methods}, {}
        for sigma in cfg.sigmas:
            curves[sigma], rows = {}, []
            for method in cfg.methods:
                runs = [_load(online_result(env_id, method, sigma, seed)) for seed in cfg.seeds]
                c = metrics[env_id][method][f"sigma={sigma}"] = cell(runs)
                curves[sigma][method] = np.array([[e["return"] for e in r["episodes"]] for r in runs])
                rows.append(
                    [
                        method,
                        f"{c['return_mean']:.0f} ± {c['return_std']:.0f}",
                        f"{c['score_mean']:.1f} ± {c['score_std']:.1f}",
                        f"{c['return_last_half']:.0f}",
                        f"{100 * c['shifted_fraction']:.0f}%",
                        f"{c['updates']:.0f}",
                        f"{c['gradient_steps']:.0f}",
                    ]
                )
                seconds = update_seconds(env_id, method, sigma, cfg.seeds)
                if seconds is not None:
                    timings.append(f"{env_id} σ={sigma} {method} {seconds:.1f} s")
            lines.append(f"\n## {env_id}, σ = {sigma} ({len(cfg.seeds)} seeds)\n")
            header = [
                "method",
                "return",
                "D4RL score",
                "return, last half",
                "steps κ < κ_TH",
                "updates",
                "gradient steps",
            ]
            lines.append(markdown_table(header, rows))
        png = Path("reports") / f"online-{env_id}.png"
        return_curves(curves, env_id, png)
        lines.append(f"\n![return over episodes]({png.name})\n")
        sweep = kappa_sweep_file(env_id)
        if sweep.exists():
            data = json.loads(sweep.read_text())
            metrics[env_id]["kappa_sweep"] = data["rows"]
            rows = [
                [f"{r['kappa_threshold']}", f"{r['return_mean']:.0f}", f"{r['updates']}"]
                for r in data["rows"]
            ]
            lines.append(f"\n### κ_TH grid search (rail, σ = {data['sigma']}, seed {data['seed']})\n")
            lines.append(markdown_table(["κ_TH", "mean return", "updates"], rows))
            lines.append(f"\n![κ_TH sweep](kappa-sweep-{env_id}.png)\n")
    with atomic_path(Path("metrics") / "online.json") as tmp:
        tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    with atomic_path(Path("reports") / "online.md") as tmp:
        tmp.write_text("".join(lines))
    env_id, sigma = params.envs[0], f"sigma={cfg.sigmas[0]}"
    cells = ", ".join(f"{m} {metrics[env_id][m][sigma]['return_mean']:.0f}" for m in cfg.methods)
    measured = "".join(f"\n  update wall time per run (logs/timing): {t}" for t in timings)
    return (
        f"online-report: {env_id} σ={cfg.sigmas[0]} mean return {cells} -> metrics/online.json, "
        f"reports/online.md{measured}"
    )
