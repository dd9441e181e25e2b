"""The agent that recorded an env's D_E, loaded again from its tier file's provenance: the project evaluates
it under the same protocol as the policies cloned from its demonstrations, so every table says how well the
demonstrator itself copes with the noise (a reference the paper's tables lack)."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from stable_baselines3 import SAC

from rail.config import DemosConfig
from rail.data.rollout import Policy
from rail.data.train import Checkpoint, checkpoint_policy
from rail.data.zoo import load_agent
from rail.envs import make_env
from rail.errors import RailError


def expert_demonstrator(cfg: DemosConfig, folder: Path, env_id: str) -> Policy:
    """The expert as it demonstrated (deterministic or not): a zoo agent from `cfg.zoo.agents_dir`, checked
    against the recorded hash, or a trained SAC expert's checkpoint in `folder`. Imported data has none."""
    path = folder / "expert.json"
    source = json.loads(path.read_text())["source"]
    deterministic = bool(source.get("deterministic", cfg.deterministic))
    if source.get("kind") == "zoo":
        agent = load_agent(Path(cfg.zoo.agents_dir) / source["agent"], env_id)
        if agent.sha256 != source["sha256"]:
            raise RailError(
                f"{path}: field 'source.sha256': {agent.zip_path} is not the agent that recorded D_E "
                f"(hash {agent.sha256[:12]}…, recorded {source['sha256'][:12]}…); rebuild the demos"
            )
        return agent.policy(deterministic)
    if source.get("kind") == "train":
        return _sac_checkpoint(env_id, folder / source["file"], int(source["checkpoint_step"]), deterministic)
    raise RailError(
        f"{path}: field 'source.kind': {source.get('kind')!r} demonstrations have no agent to evaluate "
        "(only zoo and trained experts do)"
    )


def _sac_checkpoint(env_id: str, path: Path, step: int, deterministic: bool) -> Policy:
    if not path.exists():
        raise RailError(f"{path}: not found (the trained expert's checkpoints); rebuild the demos")
    states = torch.load(path, weights_only=True)
    if step not in states:
        raise RailError(f"{path}: no checkpoint at step {step} (has {sorted(states)})")
    model = SAC("MlpPolicy", make_env(env_id), device="cpu")  # the architecture train_sac used
    return checkpoint_policy(model, Checkpoint(step, states[step]), deterministic)
