"""The self-contained recipe at a tiny budget: SAC, checkpoints, medium choice, replay-buffer tier."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rail.data.dataset import read_dataset
from rail.data.demonstrator import expert_demonstrator
from rail.errors import RailError
from rail.stages.demos import run_demos
from tests.conftest import tiny_demos


def test_train_source_end_to_end(tmp_path: Path) -> None:
    cfg = tiny_demos(source="train")
    summary = run_demos(cfg, "Hopper-v5", tmp_path)
    folder = tmp_path / "Hopper-v5"
    training = summary["training"]
    assert training["expert_step"] == 400 and training["medium_step"] == 200
    assert set(training["checkpoint_returns"]) == {"200", "400"}
    assert set(torch.load(folder / "sac_checkpoints.pt")) == {200, 400}

    replay, info = read_dataset(folder, "medium-replay")
    assert len(replay) == 200  # the buffer up to the medium checkpoint
    assert info.source["kind"] == "train-replay" and info.source["checkpoint_step"] == 200
    within = replay.episode[1:] == replay.episode[:-1]  # consecutive rows of one episode chain up
    np.testing.assert_array_equal(replay.next_obs[:-1][within], replay.obs[1:][within])
    ends = np.flatnonzero(~within)
    assert np.all(replay.terminated[ends] | replay.truncated[ends]) and replay.truncated[-1]
    assert np.all(replay.step[ends + 1] == 0)

    _, info = read_dataset(folder, "expert")
    assert info.n_episodes == 2 and info.source["checkpoint_step"] == 400
    assert info.obs_names[0] == "qpos:rootz" and info.action_names == [
        "thigh_joint",
        "leg_joint",
        "foot_joint",
    ]


def test_train_source_is_reproducible(tmp_path: Path) -> None:
    cfg = tiny_demos(source="train", supplementary_transitions={"medium": 100})
    a = run_demos(cfg, "Hopper-v5", tmp_path / "a")
    b = run_demos(cfg, "Hopper-v5", tmp_path / "b")
    assert a["tiers"] == b["tiers"] and a["training"] == b["training"]
    x, _ = read_dataset(tmp_path / "a" / "Hopper-v5", "medium")
    y, _ = read_dataset(tmp_path / "b" / "Hopper-v5", "medium")
    np.testing.assert_array_equal(x.action, y.action)


def test_the_trained_expert_that_recorded_d_e_is_loaded_again(tmp_path: Path) -> None:
    cfg = tiny_demos(source="train", deterministic=True, supplementary_transitions={"medium": 100})
    run_demos(cfg, "Hopper-v5", tmp_path)
    folder = tmp_path / "Hopper-v5"
    expert, _ = read_dataset(folder, "expert")
    policy = expert_demonstrator(cfg, folder, "Hopper-v5")
    np.testing.assert_allclose(policy(expert.obs, expert.step), expert.action, atol=1e-5)
    info = folder / "expert.json"
    record = json.loads(info.read_text())
    record["source"]["kind"] = "d4rl"  # as if D_E had been imported
    info.write_text(json.dumps(record))
    with pytest.raises(
        RailError, match=r"expert.json: field 'source.kind': 'd4rl' demonstrations have no agent"
    ):
        expert_demonstrator(cfg, folder, "Hopper-v5")
    (folder / "sac_checkpoints.pt").unlink()
    record["source"]["kind"] = "train"
    info.write_text(json.dumps(record))
    with pytest.raises(RailError, match=r"sac_checkpoints.pt: not found .*rebuild the demos"):
        expert_demonstrator(cfg, folder, "Hopper-v5")
