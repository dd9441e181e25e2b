"""`rail audit`: what happened in a run, from its MCAP alone; for a folder, every run compared by method and σ
(partial runs, from a crash or a kill, listed apart and left out of the comparison)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from rail.errors import RailError
from rail.io import atomic_path
from rail.telemetry.mcap_log import RunLog, read_run
from rail.telemetry.rerun_log import rms_error

ERRORS = {"observed_rmse": "observed", "input_rmse": "obs"}  # column -> the step field it measures


def episode_table(log: RunLog) -> pl.DataFrame:
    """Per episode; where the steps hold the noisy observation, also how far it and what the policy saw lie
    from the true state (rms over the episode's steps and dims, raw units)."""
    per_episode = log.steps.group_by("episode").agg(pl.col("shifted").sum().alias("shifted_steps"))
    errors = list(ERRORS) if "observed" in log.steps.columns and log.steps.height else []
    if errors:
        per_episode = per_episode.join(
            _squared_errors(log.steps).group_by("episode").agg(pl.col(errors).mean().sqrt()), on="episode"
        )
    columns = ["episode", "steps", "return", "score", "shifted_steps", *errors, "updates", "gradient_steps"]
    return log.episodes.join(per_episode, on="episode", how="left").select(columns).sort("episode")


def _squared_errors(steps: pl.DataFrame) -> pl.DataFrame:
    """Per step: episode, and each ERRORS field's mean squared error over dims against the true state (the
    square of what the rerun recording plots)."""
    truth = steps["true_obs"].to_list()
    squared = {name: rms_error(steps[field].to_list(), truth) ** 2 for name, field in ERRORS.items()}
    return pl.DataFrame({"episode": steps["episode"], **squared})


def update_table(log: RunLog) -> pl.DataFrame:
    """Each update with the return of the last episode before it and of the first episode after it."""
    returns = dict(zip(log.episodes["episode"].to_list(), log.episodes["return"].to_list(), strict=True))
    if log.updates.is_empty():
        return log.updates
    return log.updates.with_columns(
        pl.col("episode")
        .map_elements(lambda e: returns.get(e - 1), return_dtype=pl.Float64)
        .alias("return_before"),
        pl.col("episode")
        .map_elements(lambda e: returns.get(e + 1), return_dtype=pl.Float64)
        .alias("return_after"),
    ).select(
        "update",
        "episode",
        "step",
        "trigger",
        "samples",
        "disc_loss_before",
        "disc_loss_after",
        "policy_loss_before",
        "policy_loss_after",
        *_model_losses(log.updates),
        "gradient_steps",
        "return_before",
        "return_after",
    )


def _model_losses(updates: pl.DataFrame) -> list[str]:
    """The model-loss columns, where a method's updates fit a model of their own (ccil-kalman-online)."""
    columns = ["model_loss_before", "model_loss_after"]
    present = all(c in updates.columns for c in columns)
    return columns if present and updates["model_loss_before"].fill_nan(None).drop_nulls().len() else []


def run_row(log: RunLog) -> dict:
    run, e = log.run, log.episodes
    return {
        "env": run["env_id"],
        "method": run["method"],
        "sigma": float(run["sigma"]),
        "seed": int(run["seed"]),
        "complete": log.complete,
        "episodes": e.height,
        "return_mean": e["return"].mean(),
        "score_mean": e["score"].mean(),
        "shifted_fraction": float(log.steps["shifted"].mean()) if log.steps.height else None,
        **_run_errors(log.steps),
        "updates": int(e["updates"].sum()),
        "gradient_steps": int(e["gradient_steps"].sum()),
        "file": str(log.path),
    }


def _run_errors(steps: pl.DataFrame) -> dict[str, float | None]:
    """ERRORS over the whole run (None where its steps do not hold the noisy observation)."""
    if "observed" not in steps.columns or not steps.height:
        return dict.fromkeys(ERRORS)
    squared = _squared_errors(steps)
    return {name: float(np.sqrt(squared[name].mean())) for name in ERRORS}


def _save(table: pl.DataFrame, path: Path) -> None:
    with atomic_path(path) as tmp:
        table.write_csv(tmp)


def run_audit(path: Path, out: Path | None) -> str:
    with pl.Config(tbl_rows=60, tbl_cols=20, tbl_width_chars=160, float_precision=3):
        if path.is_dir():
            return _audit_folder(path, out or path)
        return _audit_run(path, out or path.parent)


def _audit_run(path: Path, out: Path) -> str:
    log = read_run(path)
    if log.episodes.is_empty():
        raise RailError(f"{path}: holds no finished episode (the run stopped in its first); nothing to audit")
    episodes, updates = episode_table(log), update_table(log)
    run = log.run
    print(
        f"{path}: {run['env_id']} {run['method']} σ={run['sigma']} seed {run['seed']}"
        f"{'' if log.complete else ' (INCOMPLETE: the run stopped early; whole episodes only)'}"
    )
    print(episodes)
    print(updates if updates.height else "no updates")
    stem = path.name.removesuffix(".mcap")
    _save(episodes, out / f"{stem}.episodes.csv")
    _save(updates, out / f"{stem}.updates.csv")
    return (
        f"audit {path}: {episodes.height} episodes, {log.steps.height} steps, {updates.height} updates, "
        f"mean return {episodes['return'].mean():.0f} -> {out / stem}.episodes.csv, .updates.csv"
    )


def _audit_folder(folder: Path, out: Path) -> str:
    paths = sorted(folder.rglob("*.mcap"))
    if not paths:
        raise RailError(f"{folder}: no .mcap files (online runs write logs/online/<env>/<method>/...)")
    rows = pl.DataFrame([run_row(read_run(p)) for p in paths])
    runs, partial = rows.filter(pl.col("complete")), rows.filter(~pl.col("complete"))
    if partial.height:
        print(f"partial runs (stopped early), not compared: {partial.height}")
        print(partial.sort("env", "sigma", "method", "seed"))
        _save(partial, out / "partial.csv")
    if runs.is_empty():
        raise RailError(f"{folder}: no complete run to compare ({partial.height} partial, see partial.csv)")
    comparison = (
        runs.group_by("env", "sigma", "method")
        .agg(
            pl.len().alias("runs"),
            pl.col("episodes").sum(),
            pl.col("return_mean").mean(),
            pl.col("return_mean").std().alias("return_std_seeds"),
            pl.col("score_mean").mean(),
            pl.col("shifted_fraction").mean(),
            pl.col(list(ERRORS)).mean(),
            pl.col("updates").mean(),
            pl.col("gradient_steps").mean(),
        )
        .sort("env", "sigma", "return_mean", descending=[False, False, True])
    )
    print(runs.sort("env", "sigma", "method", "seed"))
    print(comparison)
    _save(runs, out / "runs.csv")
    _save(comparison, out / "comparison.csv")
    apart = f"; {partial.height} partial runs left out -> {out / 'partial.csv'}" if partial.height else ""
    return (
        f"audit {folder}: {runs.height} runs compared by method and σ -> {out / 'comparison.csv'}, "
        f"runs.csv{apart}"
    )
