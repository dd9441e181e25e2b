"""The self-contained D4RL recipe: train an SB3 SAC expert here and keep its checkpoints.

expert = the final policy; medium = the checkpoint whose measured return is nearest one third of the final
policy's; medium-replay = SAC's replay buffer up to that checkpoint (the D4RL definition).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from rail.config import TrainConfig
from rail.data.dataset import Transitions
from rail.data.recipe import Demonstrator, Tier
from rail.data.rollout import Policy, rollout
from rail.envs import episode_seed, make_env


@dataclass(frozen=True)
class Checkpoint:
    step: int
    state: dict[str, torch.Tensor]  # the SAC actor's state_dict
    eval_return: float = float("nan")


class _Snapshots(BaseCallback):
    """Keeps the policy every `every` steps and shows training progress."""

    def __init__(self, every: int, total: int, desc: str) -> None:
        super().__init__()
        self.every, self.checkpoints = every, []
        self.bar = tqdm(total=total, desc=desc, unit="step", leave=False, mininterval=2.0)

    def _on_step(self) -> bool:
        self.bar.update(1)
        if self.num_timesteps % self.every == 0:
            self.checkpoints.append(
                Checkpoint(self.num_timesteps, copy.deepcopy(self.model.policy.actor.state_dict()))
            )
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def train_sac(env_id: str, cfg: TrainConfig, *, seed: int) -> tuple[SAC, list[Checkpoint]]:
    """SAC with the SB3 defaults, a buffer that keeps every step, and evenly spaced snapshots."""
    torch.manual_seed(seed)
    env = make_env(env_id)
    env.reset(seed=episode_seed(seed, "sac/env", 0))
    env.action_space.seed(episode_seed(seed, "sac/actions", 0))
    model = SAC(
        "MlpPolicy",
        env,
        buffer_size=cfg.total_steps,
        learning_starts=cfg.learning_starts,
        seed=seed,
        device="cpu",
        verbose=0,
    )
    every = max(1, cfg.total_steps // cfg.checkpoints)
    snapshots = _Snapshots(every, cfg.total_steps, desc=f"{env_id} SAC")
    model.learn(total_timesteps=cfg.total_steps, callback=snapshots)
    checkpoints = snapshots.checkpoints
    if not checkpoints or checkpoints[-1].step != cfg.total_steps:
        checkpoints.append(Checkpoint(cfg.total_steps, copy.deepcopy(model.policy.actor.state_dict())))
    return model, checkpoints


def checkpoint_policy(model: SAC, checkpoint: Checkpoint, deterministic: bool) -> Policy:
    actor = copy.deepcopy(model.policy.actor)
    actor.load_state_dict(checkpoint.state)
    actor.set_training_mode(False)
    return lambda obs, steps: actor.predict(obs.astype(np.float32), deterministic=deterministic)[0]


def replay_tier(model: SAC, upto: int) -> Transitions:
    """The first `upto` steps of the replay buffer; the episode cut at the end is marked truncated."""
    buffer = model.replay_buffer
    assert buffer is not None
    done = buffer.dones[:upto, 0].astype(bool)
    timeout = buffer.timeouts[:upto, 0].astype(bool)
    episode = np.concatenate([[0], np.cumsum(done[:-1])]).astype(np.int32)
    starts = np.flatnonzero(np.concatenate([[True], done[:-1]]))
    step = (np.arange(upto) - np.repeat(starts, np.diff(np.append(starts, upto)))).astype(np.int32)
    truncated = done & timeout
    truncated[-1] |= not done[-1]
    return Transitions(
        episode=episode,
        step=step,
        obs=buffer.observations[:upto, 0].astype(np.float32),
        action=model.policy.unscale_action(buffer.actions[:upto, 0]).astype(np.float32),
        reward=buffer.rewards[:upto, 0].astype(np.float32),
        terminated=done & ~timeout,
        truncated=truncated,
        next_obs=buffer.next_observations[:upto, 0].astype(np.float32),
    )


def train_demonstrators(
    env_id: str, cfg: TrainConfig, *, seed: int, deterministic: bool, n_envs: int, out: Path
) -> tuple[Demonstrator, Demonstrator, Tier, dict[str, Any]]:
    """Train, measure every checkpoint, pick expert and medium; the checkpoints are saved to `out`."""
    model, checkpoints = train_sac(env_id, cfg, seed=seed)
    measured = []
    for ck in checkpoints:
        episodes = rollout(
            env_id,
            checkpoint_policy(model, ck, deterministic),
            seed=seed,
            stream=f"eval/{ck.step}",
            n_episodes=cfg.eval_episodes,
            n_envs=n_envs,
            desc=f"{env_id} eval step {ck.step}",
        )
        measured.append(Checkpoint(ck.step, ck.state, float(np.mean([e.reward.sum() for e in episodes]))))
    final = measured[-1]
    candidates = measured[:-1] or measured
    medium = min(candidates, key=lambda ck: abs(ck.eval_return - final.eval_return / 3))
    torch.save({ck.step: ck.state for ck in measured}, out / "sac_checkpoints.pt")

    def provenance(ck: Checkpoint) -> dict[str, Any]:
        return {
            "kind": "train",
            "algo": "sac",
            "checkpoint_step": ck.step,
            "total_steps": cfg.total_steps,
            "eval_return": ck.eval_return,
            "file": "sac_checkpoints.pt",
            "deterministic": deterministic,
        }

    expert = Demonstrator(checkpoint_policy(model, final, deterministic), provenance(final))
    medium_demo = Demonstrator(checkpoint_policy(model, medium, deterministic), provenance(medium))
    replay = Tier(
        replay_tier(model, medium.step),
        {**provenance(medium), "kind": "train-replay"},
        f"SAC's replay buffer up to the medium checkpoint (step {medium.step})",
    )
    curve = {
        "checkpoint_returns": {str(ck.step): ck.eval_return for ck in measured},
        "expert_step": final.step,
        "medium_step": medium.step,
    }
    return expert, medium_demo, replay, curve
