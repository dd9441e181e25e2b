"""The zoo source with the real pretrained agents (skipped where ../shared/agents is absent)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rail.config import ZooConfig
from rail.data.dataset import read_dataset
from rail.data.demonstrator import expert_demonstrator
from rail.data.rollout import rollout
from rail.data.zoo import choose_roles, find_agents, load_agent
from rail.envs import d4rl_score
from rail.errors import RailError
from rail.stages.demos import run_demos
from tests.conftest import tiny_demos


def test_tqc_hopper_agent_is_an_expert(agents_dir: Path) -> None:
    """A statistic that holds on any x86-64 CPU: stochastic Hopper episodes often fall (measured on Intel
    Xeon, 16 episodes: 1392 to 3700, half of them cut short), so one or two episodes are a coin toss. The
    median of 16 was 3040; a broken load (no normalisation, wrong spaces) scores like a2c (about 800)."""
    agent = load_agent(find_agents(agents_dir, "Hopper-v5")["tqc"], "Hopper-v5")
    episodes = rollout(
        "Hopper-v5", agent.policy(deterministic=False), seed=0, stream="test", n_episodes=16, n_envs=8
    )
    returns = np.array([e.reward.sum() for e in episodes])
    assert np.median(returns) > 2000, returns  # D4RL 62; its expert reference is 3234
    assert d4rl_score("Hopper-v5", returns.max()) > 85


def test_time_feature_and_ant_padding_agents_act(agents_dir: Path) -> None:
    walker = load_agent(find_agents(agents_dir, "Walker2d-v5")["ppo"], "Walker2d-v5")
    ant = load_agent(find_agents(agents_dir, "Ant-v5")["ars"], "Ant-v5")
    assert walker.time_feature and walker.pad == 0
    assert ant.pad == 84 and not ant.time_feature
    episodes = rollout(
        "Ant-v5", ant.policy(deterministic=True), seed=0, stream="test", n_episodes=1, n_envs=1
    )
    # ARS Ant is deterministic and stable: 8 episodes scored 2297 to 2365 (Intel Xeon), ~2350 on AMD EPYC
    assert episodes[0].reward.sum() > 1500


def test_zoo_source_writes_every_tier(agents_dir: Path, tmp_path: Path) -> None:
    cfg = tiny_demos(source="zoo", zoo=ZooConfig(agents_dir=str(agents_dir), probe_episodes=1, expert="tqc"))
    summary = run_demos(cfg, "Hopper-v5", tmp_path)
    tiers = summary["tiers"]
    assert list(tiers) == ["expert", "medium-expert", "medium", "medium-replay", "random"]
    assert tiers["expert"]["episodes"] == 2
    # an order, not a level: two stochastic expert episodes may both fall (worst seen 1392, D4RL 43; a2c ~25)
    assert tiers["expert"]["d4rl_score"] > tiers["medium"]["d4rl_score"] > tiers["random"]["d4rl_score"]
    assert summary["roles"]["expert"] == "tqc" and summary["roles"]["medium"] != "tqc"
    for tier in tiers:
        assert (tmp_path / "Hopper-v5" / f"{tier}.parquet").is_file()


def test_the_zoo_expert_that_recorded_d_e_is_loaded_again(agents_dir: Path, tmp_path: Path) -> None:
    zoo = ZooConfig(agents_dir=str(agents_dir), probe_episodes=1, expert="tqc")
    cfg = tiny_demos(source="zoo", deterministic=True, zoo=zoo, supplementary_transitions={"medium": 100})
    run_demos(cfg, "Hopper-v5", tmp_path)
    folder = tmp_path / "Hopper-v5"
    expert, _ = read_dataset(folder, "expert")
    policy = expert_demonstrator(cfg, folder, "Hopper-v5")  # TQC with its time feature: it needs the steps
    np.testing.assert_allclose(policy(expert.obs, expert.step), expert.action, atol=1e-5)
    info = folder / "expert.json"
    record = json.loads(info.read_text())
    record["source"]["sha256"] = "0" * 64
    info.write_text(json.dumps(record))
    with pytest.raises(RailError, match=r"field 'source.sha256': .* is not the agent that recorded D_E"):
        expert_demonstrator(cfg, folder, "Hopper-v5")


def test_wrong_agents_folders(tmp_path: Path, agents_dir: Path) -> None:
    cfg = ZooConfig(agents_dir=str(tmp_path / "absent"))
    with pytest.raises(RailError, match=r"field 'demos\.zoo\.agents_dir': folder .*absent not found"):
        choose_roles(cfg, "Hopper-v5", seed=0, deterministic=False, n_envs=1)
    (tmp_path / "empty").mkdir()
    with pytest.raises(RailError, match="has no agent for Hopper-v5"):
        choose_roles(
            ZooConfig(agents_dir=str(tmp_path / "empty")), "Hopper-v5", seed=0, deterministic=False, n_envs=1
        )
    with pytest.raises(RailError, match=r"field 'demos\.zoo\.expert': no sac agent for Hopper-v5"):
        choose_roles(
            ZooConfig(agents_dir=str(agents_dir), expert="sac"),
            "Hopper-v5",
            seed=0,
            deterministic=False,
            n_envs=1,
        )
    broken = tmp_path / "broken" / "tqc" / "Hopper-v3_1"
    broken.mkdir(parents=True)
    (broken / "Hopper-v3.zip").write_bytes(b"not a zip")
    with pytest.raises(RailError, match=r"Hopper-v3\.zip: cannot load as an SB3 tqc agent"):
        load_agent(broken / "Hopper-v3.zip", "Hopper-v5")


def test_agent_for_another_env_is_refused(agents_dir: Path, tmp_path: Path) -> None:
    """A Walker2d agent filed under Hopper's name: its network does not fit Hopper's observation."""
    fake = tmp_path / "tqc" / "Hopper-v3_1"
    fake.mkdir(parents=True)
    shutil.copy(agents_dir / "tqc" / "Walker2d-v3_1" / "Walker2d-v3.zip", fake / "Hopper-v3.zip")
    with pytest.raises(RailError, match="cannot load as an SB3 tqc agent for Hopper-v5"):
        load_agent(fake / "Hopper-v3.zip", "Hopper-v5")
