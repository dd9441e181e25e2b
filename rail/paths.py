"""Where each stage reads and writes, relative to the repository root (the layout dvc.yaml declares)."""

from __future__ import annotations

from pathlib import Path

DATA = Path("data")


def demos_dir(env_id: str) -> Path:
    return DATA / "demos" / env_id


def density_dir(env_id: str) -> Path:
    return DATA / "density" / env_id


def discriminator_dir(env_id: str, method: str) -> Path:
    return DATA / "discriminator" / env_id / method


def dynamics_dir(env_id: str) -> Path:
    return DATA / "dynamics" / env_id


def policy_dir(env_id: str, method: str) -> Path:
    return DATA / "policy" / env_id / method


def evaluation_file(env_id: str, method: str) -> Path:
    return DATA / "evaluation" / env_id / f"{method}.json"


def online_name(method: str, sigma: float, seed: int) -> Path:
    return Path(method) / f"sigma-{sigma}" / f"seed-{seed}"


def online_result(env_id: str, method: str, sigma: float, seed: int) -> Path:
    return DATA / "online" / env_id / online_name(method, sigma, seed).with_suffix(".json")


def kappa_sweep_file(env_id: str) -> Path:
    return DATA / "kappa_sweep" / f"{env_id}.json"


def online_log(env_id: str, method: str, sigma: float, seed: int, suffix: str) -> Path:
    """`logs/online/<env>/<method>/sigma-<σ>/seed-<k>.{mcap,rrd}`."""
    return Path("logs") / "online" / env_id / online_name(method, sigma, seed).with_suffix(suffix)


def online_timing(env_id: str, method: str, sigma: float, seed: int) -> Path:
    """`logs/timing/online/...json`: wall times of a run, outside every versioned output (DVC or git)."""
    return Path("logs") / "timing" / "online" / env_id / online_name(method, sigma, seed).with_suffix(".json")
