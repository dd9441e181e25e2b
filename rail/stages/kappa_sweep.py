"""`rail kappa-sweep`: the paper's grid search of κ_TH, one rail online run per threshold (no telemetry)."""

from __future__ import annotations

import json
import time
from pathlib import Path

from rail.config import Params
from rail.io import atomic_path
from rail.online.run import run_episodes
from rail.paths import kappa_sweep_file
from rail.stages.online import Run, prepare, summarise
from rail.telemetry.plots import kappa_sweep_curve


def run_kappa_sweep(params: Params, env_id: str) -> str:
    start = time.monotonic()
    cfg = params.kappa_sweep
    rows = []
    for threshold in cfg.thresholds:
        spec, _ = prepare(params, Run(env_id, "rail", cfg.sigma, cfg.seed, threshold, cfg.episodes))
        result = run_episodes(spec, None, desc=f"κ_TH={threshold}")
        rows.append({"kappa_threshold": threshold, **summarise(result.episodes)})
        print(
            f"  κ_TH={threshold}: return {rows[-1]['return_mean']:.0f}, {rows[-1]['updates']} updates "
            f"({sum(result.update_seconds):.1f} s)",
            flush=True,
        )
    out = kappa_sweep_file(env_id)
    with atomic_path(out) as tmp:
        tmp.write_text(
            json.dumps({"env_id": env_id, "sigma": cfg.sigma, "seed": cfg.seed, "rows": rows}, indent=1)
            + "\n"
        )
    png = Path("reports") / f"kappa-sweep-{env_id}.png"
    kappa_sweep_curve(
        [r["kappa_threshold"] for r in rows],
        [r["return_mean"] for r in rows],
        [r["updates"] for r in rows],
        env_id,
        png,
    )
    best = max(rows, key=lambda r: r["return_mean"])
    return (
        f"kappa-sweep {env_id} σ={cfg.sigma}: {len(rows)} thresholds x {cfg.episodes} episodes | best κ_TH "
        f"{best['kappa_threshold']} (return {best['return_mean']:.0f}) | {time.monotonic() - start:.0f} s -> {out}, {png}"
    )
