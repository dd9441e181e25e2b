from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from rail.data.dataset import (
    Episode,
    Transitions,
    check_dims,
    dataset_paths,
    describe,
    read_dataset,
    write_dataset,
)
from rail.errors import RailError


def make_episodes(
    rng: np.random.Generator, lengths: list[int], obs_dim: int = 3, act_dim: int = 2
) -> list[Episode]:
    return [
        Episode(
            obs=rng.normal(size=(n + 1, obs_dim)),
            action=rng.uniform(-1, 1, (n, act_dim)),
            reward=rng.normal(size=n),
            terminated=i % 2 == 0,
            truncated=i % 2 == 1,
        )
        for i, n in enumerate(lengths)
    ]


def sample(rng: np.random.Generator) -> Transitions:
    return Transitions.from_episodes(make_episodes(rng, [5, 3, 7]))


def info_for(data: Transitions, tier: str = "expert"):
    return describe(
        data,
        env_id="Hopper-v5",
        tier=tier,
        obs_names=["a", "b", "c"],
        action_names=["x", "y"],
        source={"kind": "test"},
        seed=1,
    )


def test_from_episodes_lays_out_steps_and_episode_ends() -> None:
    data = sample(np.random.default_rng(0))
    assert len(data) == 15 and data.n_episodes == 3
    np.testing.assert_array_equal(data.episode, [0] * 5 + [1] * 3 + [2] * 7)
    np.testing.assert_array_equal(data.step[:8], [0, 1, 2, 3, 4, 0, 1, 2])
    assert list(np.flatnonzero(data.terminated)) == [4, 14] and list(np.flatnonzero(data.truncated)) == [7]
    np.testing.assert_array_equal(data.next_obs[:4], data.obs[1:5])


def test_round_trip_returns_the_same_numpy_arrays(tmp_path: Path) -> None:
    data = sample(np.random.default_rng(1))
    write_dataset(tmp_path, data, info_for(data))
    back, info = read_dataset(tmp_path, "expert")
    for name in ("episode", "step", "obs", "action", "reward", "terminated", "truncated", "next_obs"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
        assert isinstance(getattr(back, name), np.ndarray)
    assert back.obs.shape == (15, 3) and back.obs.dtype == np.float32
    assert info == info_for(data)
    meta = json.loads((tmp_path / "expert.json").read_text())
    assert meta["schema_version"] == 1 and meta["n_transitions"] == 15 and meta["n_episodes"] == 3
    returns = data.episode_returns()
    assert meta["returns"]["mean"] == pytest.approx(returns.mean()) and meta["returns"][
        "max"
    ] == pytest.approx(returns.max())


def test_concat_keeps_episodes_distinct() -> None:
    rng = np.random.default_rng(2)
    a, b = sample(rng), sample(rng)
    both = Transitions.concat([a, b])
    assert both.n_episodes == 6 and len(both) == 30
    np.testing.assert_allclose(
        both.episode_returns(), np.concatenate([a.episode_returns(), b.episode_returns()])
    )


def test_nan_values_are_refused_on_write_and_nothing_is_left(tmp_path: Path) -> None:
    data = sample(np.random.default_rng(3))
    data.obs[4, 1] = np.nan
    with pytest.raises(RailError, match=r"column 'obs' has 1 NaN/inf values \(first at row 4\)"):
        write_dataset(tmp_path, data, info_for(data))
    assert list(tmp_path.iterdir()) == []


def test_nan_values_written_by_someone_else_are_refused_on_read(tmp_path: Path) -> None:
    data = sample(np.random.default_rng(4))
    write_dataset(tmp_path, data, info_for(data))
    parquet, _ = dataset_paths(tmp_path, "expert")
    frame = pl.read_parquet(parquet).with_columns(pl.col("reward") * np.inf)
    frame.write_parquet(parquet)
    with pytest.raises(RailError, match="column 'reward' has 15 NaN/inf"):
        read_dataset(tmp_path, "expert")


def test_truncated_parquet_is_refused(tmp_path: Path) -> None:
    data = sample(np.random.default_rng(5))
    write_dataset(tmp_path, data, info_for(data))
    parquet, _ = dataset_paths(tmp_path, "expert")
    parquet.write_bytes(parquet.read_bytes()[: parquet.stat().st_size // 2])
    with pytest.raises(RailError, match=r"expert.parquet: not a readable Parquet dataset"):
        read_dataset(tmp_path, "expert")


def test_foreign_parquet_is_refused_naming_the_column(tmp_path: Path) -> None:
    data = sample(np.random.default_rng(6))
    write_dataset(tmp_path, data, info_for(data))
    parquet, _ = dataset_paths(tmp_path, "expert")
    pl.DataFrame({"episode": [1, 2], "step": [0, 1]}).write_parquet(parquet)
    with pytest.raises(RailError, match="column 'episode' should be Int32"):
        read_dataset(tmp_path, "expert")


def test_metadata_that_disagrees_with_the_data_is_refused(tmp_path: Path) -> None:
    data = sample(np.random.default_rng(7))
    write_dataset(tmp_path, data, info_for(data))
    _, meta_path = dataset_paths(tmp_path, "expert")
    meta = json.loads(meta_path.read_text())
    meta["obs_dim"] = 4
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(RailError, match=r"column 'obs' should be Array\(Float32, 4\)"):
        read_dataset(tmp_path, "expert")
    meta["schema_version"] = 99
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(RailError, match="field 'schema_version' is 99"):
        read_dataset(tmp_path, "expert")
    meta_path.write_text("{not json")
    with pytest.raises(RailError, match="not a JSON metadata file"):
        read_dataset(tmp_path, "expert")


def test_dims_must_match_the_env() -> None:
    data = sample(np.random.default_rng(8))
    with pytest.raises(RailError, match="field 'obs_dim' is 3, but Hopper-v5 observes 11"):
        check_dims(info_for(data), 11, 3, "data/demos/Hopper-v5/expert.json")
    check_dims(info_for(data), 3, 2, "ok")
