"""The one demonstration-dataset format: a Parquet file of transitions plus a JSON metadata file beside it.

Columns: episode, step, obs, action, reward, terminated, truncated, next_obs (arrays as fixed-size lists).
The JSON holds the schema version, env, dims and names, tier, provenance, seed, sizes and return statistics.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from rail.envs import d4rl_score
from rail.errors import RailError
from rail.io import atomic_path

SCHEMA_VERSION = 1
ARRAY_COLUMNS = ("obs", "action", "next_obs")
SCALAR_COLUMNS = {
    "episode": pl.Int32,
    "step": pl.Int32,
    "reward": pl.Float32,
    "terminated": pl.Boolean,
    "truncated": pl.Boolean,
}
COLUMNS = ("episode", "step", "obs", "action", "reward", "terminated", "truncated", "next_obs")  # file order


@dataclass(frozen=True)
class Episode:
    """One rollout: `obs` has one more row than `action` (the observation after the last step)."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    terminated: bool
    truncated: bool

    def __post_init__(self) -> None:
        if len(self.obs) != len(self.action) + 1 or len(self.reward) != len(self.action):
            raise ValueError(f"episode arrays disagree: obs {len(self.obs)}, action {len(self.action)}")


@dataclass(frozen=True)
class Transitions:
    """Column arrays of a dataset, one row per environment step."""

    episode: np.ndarray  # (N,) int32, 0.. in file order
    step: np.ndarray  # (N,) int32, 0.. within each episode
    obs: np.ndarray  # (N, obs_dim) float32
    action: np.ndarray  # (N, action_dim) float32
    reward: np.ndarray  # (N,) float32
    terminated: np.ndarray  # (N,) bool: the env reached a terminal state at this step
    truncated: np.ndarray  # (N,) bool: the episode was cut here (time limit or end of data)
    next_obs: np.ndarray  # (N, obs_dim) float32

    def __len__(self) -> int:
        return len(self.reward)

    @property
    def n_episodes(self) -> int:
        return int(self.episode.max()) + 1 if len(self) else 0

    def episode_returns(self) -> np.ndarray:
        return np.bincount(self.episode, weights=self.reward.astype(np.float64), minlength=self.n_episodes)

    @staticmethod
    def from_episodes(episodes: list[Episode]) -> Transitions:
        lengths = np.array([len(e.action) for e in episodes], dtype=np.int64)
        ends = np.cumsum(lengths) - 1
        terminated = np.zeros(lengths.sum(), dtype=bool)
        truncated = np.zeros(lengths.sum(), dtype=bool)
        terminated[ends] = [e.terminated for e in episodes]
        truncated[ends] = [e.truncated and not e.terminated for e in episodes]
        return Transitions(
            episode=np.repeat(np.arange(len(episodes), dtype=np.int32), lengths),
            step=np.concatenate([np.arange(n, dtype=np.int32) for n in lengths]),
            obs=np.concatenate([e.obs[:-1] for e in episodes]).astype(np.float32),
            action=np.concatenate([e.action for e in episodes]).astype(np.float32),
            reward=np.concatenate([e.reward for e in episodes]).astype(np.float32),
            terminated=terminated,
            truncated=truncated,
            next_obs=np.concatenate([e.obs[1:] for e in episodes]).astype(np.float32),
        )

    def select_episodes(self, ids: np.ndarray) -> Transitions:
        """The rows of episodes `ids`, in that order, renumbered 0.. (episodes are contiguous runs of rows)."""
        ids = np.asarray(ids, dtype=np.int64)
        starts = np.flatnonzero(np.concatenate([[True], self.episode[1:] != self.episode[:-1]]))
        ends = np.append(starts[1:], len(self))
        rows = np.concatenate([np.arange(starts[i], ends[i]) for i in ids])
        columns = {f.name: getattr(self, f.name)[rows] for f in dataclasses.fields(Transitions)}
        columns["episode"] = np.repeat(np.arange(len(ids), dtype=np.int32), ends[ids] - starts[ids])
        return Transitions(**columns)

    def head(self, n: int) -> Transitions:
        """The first `n` rows; an episode cut short by the end is marked truncated there."""
        columns = {f.name: getattr(self, f.name)[:n].copy() for f in dataclasses.fields(Transitions)}
        if n < len(self) and self.episode[n] == self.episode[n - 1]:
            columns["truncated"][n - 1] = True
        return Transitions(**columns)

    @staticmethod
    def concat(parts: list[Transitions]) -> Transitions:
        """Join datasets end to end, renumbering episodes so that they stay distinct."""
        offsets = np.cumsum([0] + [p.n_episodes for p in parts[:-1]])
        columns = {
            f.name: np.concatenate([getattr(p, f.name) for p in parts])
            for f in dataclasses.fields(Transitions)
        }
        columns["episode"] = np.concatenate(
            [p.episode + o for p, o in zip(parts, offsets, strict=True)]
        ).astype(np.int32)
        return Transitions(**columns)


@dataclass(frozen=True)
class DatasetInfo:
    """The metadata file of a dataset."""

    env_id: str
    tier: str
    obs_dim: int
    action_dim: int
    obs_names: list[str]
    action_names: list[str]
    source: dict[str, Any]  # kind (zoo/train/minari/d4rl/random) and its provenance: agent file + sha256, ...
    seed: int | None
    n_episodes: int
    n_transitions: int
    returns: dict[str, float]  # per-episode return: mean, std, min, max
    d4rl_score: dict[str, float]  # the same, as D4RL normalised scores
    description: str = ""
    schema_version: int = SCHEMA_VERSION
    extra: dict[str, Any] = field(default_factory=dict)


def describe(
    data: Transitions,
    *,
    env_id: str,
    tier: str,
    obs_names: list[str],
    action_names: list[str],
    source: dict[str, Any],
    seed: int | None,
    description: str = "",
    extra: dict[str, Any] | None = None,
) -> DatasetInfo:
    """Metadata for `data`, with its return statistics computed."""
    returns = data.episode_returns()

    def stats(x: np.ndarray) -> dict[str, float]:
        return {"mean": float(x.mean()), "std": float(x.std()), "min": float(x.min()), "max": float(x.max())}

    return DatasetInfo(
        env_id=env_id,
        tier=tier,
        obs_dim=data.obs.shape[1],
        action_dim=data.action.shape[1],
        obs_names=obs_names,
        action_names=action_names,
        source=source,
        seed=seed,
        n_episodes=data.n_episodes,
        n_transitions=len(data),
        returns=stats(returns),
        d4rl_score=stats(np.asarray(d4rl_score(env_id, returns))),
        description=description,
        extra=extra or {},
    )


def dataset_paths(folder: Path, tier: str) -> tuple[Path, Path]:
    return folder / f"{tier}.parquet", folder / f"{tier}.json"


def write_dataset(folder: Path, data: Transitions, info: DatasetInfo) -> None:
    """Write `<tier>.parquet` and `<tier>.json` into `folder`, each atomically."""
    check_finite(data, f"dataset {info.env_id}/{info.tier}")
    parquet_path, json_path = dataset_paths(folder, info.tier)
    frame = pl.DataFrame(
        [pl.Series(name, getattr(data, name), dtype=dtype) for name, dtype in SCALAR_COLUMNS.items()]
        + [
            pl.Series(name, getattr(data, name), dtype=pl.Array(pl.Float32, getattr(data, name).shape[1]))
            for name in ARRAY_COLUMNS
        ]
    ).select(list(COLUMNS))
    with atomic_path(parquet_path) as tmp:
        frame.write_parquet(tmp)
    with atomic_path(json_path) as tmp:
        tmp.write_text(json.dumps(dataclasses.asdict(info), indent=2) + "\n")


def read_info(json_path: Path) -> DatasetInfo:
    try:
        raw = json.loads(json_path.read_text())
    except FileNotFoundError:
        raise RailError(f"{json_path}: metadata file not found (re-run `rail demos`)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RailError(f"{json_path}: not a JSON metadata file: {exc}") from None
    if not isinstance(raw, dict) or raw.get("schema_version") != SCHEMA_VERSION:
        found = raw.get("schema_version") if isinstance(raw, dict) else None
        raise RailError(f"{json_path}: field 'schema_version' is {found!r}, this rail reads {SCHEMA_VERSION}")
    names = {f.name for f in dataclasses.fields(DatasetInfo)}
    missing = sorted(n for n in names - set(raw) if n not in ("description", "extra"))
    if missing:
        raise RailError(f"{json_path}: missing field '{missing[0]}'")
    return DatasetInfo(**{k: v for k, v in raw.items() if k in names})


def read_dataset(folder: str | Path, tier: str) -> tuple[Transitions, DatasetInfo]:
    """Load one tier of a `demos` folder: its columns as numpy arrays and its metadata, checked together."""
    parquet_path, json_path = dataset_paths(Path(folder), tier)
    info = read_info(json_path)
    try:
        frame = pl.read_parquet(parquet_path)
    except FileNotFoundError:
        raise RailError(f"{parquet_path}: dataset file not found (re-run `rail demos`)") from None
    except Exception as exc:  # polars raises several types for truncated or foreign files
        raise RailError(
            f"{parquet_path}: not a readable Parquet dataset ({type(exc).__name__}: {exc})"
        ) from None
    dims = {"obs": info.obs_dim, "action": info.action_dim, "next_obs": info.obs_dim}
    for name, dtype in SCALAR_COLUMNS.items():
        _check_present(frame, name, parquet_path)
        if frame.schema.get(name) != dtype:
            raise RailError(
                f"{parquet_path}: column '{name}' should be {dtype}, found {frame.schema.get(name)}"
            )
    for name, dim in dims.items():
        _check_present(frame, name, parquet_path)
        if frame.schema.get(name) != pl.Array(pl.Float32, dim):
            raise RailError(
                f"{parquet_path}: column '{name}' should be Array(Float32, {dim}) as {json_path.name} says, "
                f"found {frame.schema.get(name)}"
            )
    data = Transitions(
        **{name: frame[name].to_numpy() for name in SCALAR_COLUMNS},
        **{name: frame[name].to_numpy() for name in ARRAY_COLUMNS},
    )
    if len(data) != info.n_transitions:
        raise RailError(
            f"{json_path}: field 'n_transitions' says {info.n_transitions}, {parquet_path.name} has {len(data)}"
        )
    check_finite(data, str(parquet_path))
    return data, info


def _check_present(frame: pl.DataFrame, name: str, parquet_path: Path) -> None:
    """E.g. a file without next observations or episode-end flags, which the dynamics models need."""
    if name not in frame.schema:
        raise RailError(
            f"{parquet_path}: no column '{name}' (a rail dataset has {', '.join(COLUMNS)}); "
            "rebuild it with `rail demos`"
        )


def check_finite(data: Transitions, where: str) -> None:
    for name in ("obs", "action", "reward", "next_obs"):
        bad = ~np.isfinite(getattr(data, name))
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise RailError(
                f"{where}: column '{name}' has {int(bad.sum())} NaN/inf values (first at row {row})"
            )


def check_dims(info: DatasetInfo, obs_dim: int, action_dim: int, where: str) -> None:
    """Stop when a dataset does not fit the env it is used with."""
    if info.obs_dim != obs_dim:
        raise RailError(f"{where}: field 'obs_dim' is {info.obs_dim}, but {info.env_id} observes {obs_dim}")
    if info.action_dim != action_dim:
        raise RailError(
            f"{where}: field 'action_dim' is {info.action_dim}, but {info.env_id} acts in {action_dim}"
        )
