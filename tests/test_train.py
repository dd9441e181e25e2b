"""The self-contained recipe at a tiny budget: SAC, checkpoints, medium choice, replay-buffer tier."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from rail.data.dataset import read_dataset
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
