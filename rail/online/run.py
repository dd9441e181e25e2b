"""One lifelong online run: deploy a policy in the noisy env for several episodes, score every state with κ,
count shifted steps (update-time management), let the method's learner (`rail.methods.online`) learn from
each step and update when it asks, and record every step and update.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from rail.envs import ObservationNoise, d4rl_score, episode_seed
from rail.evaluation import Estimator, EstimatorSpec
from rail.methods.online import Learner, Transition
from rail.models.nets import Discriminator, GaussianPolicy
from rail.models.numpy_nets import NumpyDiscriminator, NumpyPolicy
from rail.online.shift import ShiftScorer, UpdateTimeManager


class RunRecorder(Protocol):
    """Where a run's records go (the MCAP and rerun writers); `None` records nothing."""

    def step(self, record: dict[str, Any], time_ns: int) -> None: ...
    def update(self, record: dict[str, Any], time_ns: int) -> None: ...
    def episode(
        self, record: dict[str, Any], columns: dict[str, np.ndarray], updates: list[dict]
    ) -> None: ...


@dataclass
class RunSpec:
    env: ObservationNoise
    policy: GaussianPolicy  # one model; updated in place by the learner
    disc: Discriminator
    scorer: ShiftScorer
    utm: UpdateTimeManager
    learner: Learner | None  # None: frozen
    episodes: int
    seed: int  # episode starts and noise draws (the same for every method)
    action_seed: int
    act_scale: float  # τ: a = μ(s) + τ·σ(s)·ε (1: a ~ π(·|s), 0: μ(s))
    env_id: str
    estimator: EstimatorSpec | None = None  # the policy acts on its estimate; a new filter every episode


@dataclass
class RunResult:
    """One record per episode (deterministic), and the wall time of each update, kept apart from them."""

    episodes: list[dict[str, Any]] = field(default_factory=list)
    update_seconds: list[float] = field(default_factory=list)


# per-step fields kept in memory for the episode's rerun block
COLUMNS = ("global_step", "qpos", "true_obs", "observed", "obs", "kappa", "p_expert", "p_supp", "reward", "d")
# the losses of what an update did not train (NaN); a learner's record gives those it did
NO_LOSS = {
    f"{part}_loss_{when}": float("nan")
    for part in ("disc", "policy", "model")
    for when in ("before", "after")
}


def choose_action(
    actor: NumpyPolicy,
    seen: np.ndarray,
    rng: np.random.Generator,
    scale: float,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """μ(s) + scale·σ(s)·ε clipped to [low, high]: a ~ π(·|s) at scale 1, μ(s) at 0 (which draws nothing).
    On a filter's posterior points (K, obs_dim), the mean of their μ, clipped, as the offline evaluation acts
    (at scale 0 only: `build_run`)."""
    if seen.ndim == 2:
        return np.clip(actor.mean_act(seen), low, high)
    noise = rng.standard_normal(actor.act_dim) * scale if scale else np.zeros(actor.act_dim)
    return actor.act(seen, noise, low, high)


def step_record(
    episode: int,
    step: int,
    global_step: int,
    dt: float,
    true_obs: np.ndarray,
    observed: np.ndarray,
    obs: np.ndarray,
    qpos: np.ndarray,
    action: np.ndarray,
    reward: float,
    scores: tuple[float, float, float],
) -> dict[str, Any]:
    """The `/rail/step` message of one step, less the UTM fields and d(s, a): `observed` is the noisy
    observation, `obs` what the policy saw (the same, or its filter's estimate)."""
    kappa, p_e, p_s = scores
    return {
        "episode": episode,
        "step": step,
        "global_step": global_step,
        "sim_time": step * dt,
        "true_obs": true_obs,
        "observed": observed,
        "obs": obs,
        "qpos": qpos,
        "action": action,
        "reward": reward,
        "kappa": kappa,
        "p_expert": p_e,
        "p_supp": p_s,
    }


def score_actions(critic: NumpyDiscriminator, records: list[dict[str, Any]]) -> None:
    """Set d(s, a) of every record in one batched forward pass."""
    d = critic(np.array([r["obs"] for r in records]), np.array([r["action"] for r in records]))
    for record, value in zip(records, d, strict=True):
        record["d"] = float(value)


class _StepLog:
    """Step records wait here until the discriminator they were scored with is about to change (an update)
    or the episode ends; then d(s, a) of the whole block is one batched forward pass."""

    def __init__(self, recorder: RunRecorder | None, dt: float) -> None:
        self.recorder, self.dt = recorder, dt
        self.pending: list[dict[str, Any]] = []
        self.columns: dict[str, list] = {k: [] for k in COLUMNS}

    def flush(self, critic: NumpyDiscriminator) -> None:
        if not self.pending:
            return
        score_actions(critic, self.pending)
        for record in self.pending:
            if self.recorder:
                self.recorder.step(record, round(record["global_step"] * self.dt * 1e9))
            for k in COLUMNS:
                self.columns[k].append(record[k])
        self.pending.clear()


def _estimate(
    filtering: Estimator | None, obs: np.ndarray, action: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(what the policy acts on, the state κ, the records and the learner see) after `obs`: the observation
    itself twice; the filter's estimate after `action` led to it (no action: the episode's first) twice; or
    the posterior's points (K, d) and their mean, the estimate (they are mirrored pairs about it)."""
    if filtering is None:
        return obs, obs
    if action is None:
        seen = filtering.reset(obs[None, None])[0, 0]
    else:
        seen = filtering.step(action[None, None], obs[None, None], np.ones((1, 1), dtype=bool))[0, 0]
    return seen, seen.mean(0) if seen.ndim == 2 else seen


def run_episodes(spec: RunSpec, recorder: RunRecorder | None, desc: str) -> RunResult:
    """Play `spec.episodes` episodes with one policy that carries over. With an estimator, the policy, κ, the
    learner and the records see its estimates in place of the noisy observations (a policy on its posterior's
    points acts on them, the rest see their mean); each episode starts a new filter, so an update of the
    estimator's model (at an episode's end) acts from the next episode on."""
    env, learner = spec.env, spec.learner
    actor, critic = NumpyPolicy(spec.policy), NumpyDiscriminator(spec.disc)
    rng = np.random.default_rng(spec.action_seed)
    low, high = env.action_space.low, env.action_space.high
    unbounded = np.full(len(low), np.inf)  # the sampled action as drawn: policy gradients score it unclipped
    sim = env.unwrapped.data  # type: ignore[attr-defined]
    dt = float(env.unwrapped.dt)  # type: ignore[attr-defined]
    result, global_step, n_updates = RunResult(), 0, 0
    for e in tqdm(range(spec.episodes), desc=desc, unit="ep", leave=False, mininterval=2.0):
        observed, info = env.reset(seed=episode_seed(spec.seed, "online", e))
        filtering = spec.estimator.start() if spec.estimator is not None else None
        (acted_on, obs), true_obs = _estimate(filtering, observed), info["true_obs"]
        spec.utm.new_episode()
        log = _StepLog(recorder, dt)
        updates: list[dict] = []
        ret, shifted_steps, step = 0.0, 0, 0
        while True:
            kappa, p_e, p_s = spec.scorer(obs)
            sampled = choose_action(actor, acted_on, rng, spec.act_scale, -unbounded, unbounded)
            action = np.clip(sampled, low, high)
            counted, shifted, triggered = spec.utm.step(kappa)
            qpos = sim.qpos.copy()
            next_observed, reward, terminated, truncated, info = env.step(action)
            next_acted_on, next_obs = _estimate(filtering, next_observed, action)
            log.pending.append(
                step_record(
                    e, step, global_step, dt, true_obs, observed, obs, qpos, action, reward, (kappa, p_e, p_s)
                )
                | {"shifted": shifted, "shift_count": spec.utm.count}
            )
            seen = Transition(
                obs=obs,
                sampled_action=sampled,
                action=action,
                kappa=kappa,
                shifted=shifted,
                counted=counted,
                triggered=triggered,
                reward=reward,
                next_obs=next_obs,
                terminated=terminated,
                truncated=truncated,
            )
            if learner is not None and learner.observe(seen):
                log.flush(critic)
                start = time.perf_counter()
                update = {
                    "update": n_updates,
                    "episode": e,
                    "step": step,
                    "global_step": global_step,
                    **NO_LOSS,
                    **learner.update(),
                }
                result.update_seconds.append(time.perf_counter() - start)
                actor, critic = NumpyPolicy(spec.policy), NumpyDiscriminator(spec.disc)
                n_updates += 1
                updates.append(update)
                if recorder:
                    recorder.update(update, round(global_step * dt * 1e9))
            ret += reward
            shifted_steps += shifted
            acted_on, obs, observed, true_obs = next_acted_on, next_obs, next_observed, info["true_obs"]
            step += 1
            global_step += 1
            if terminated or truncated:
                break
        log.flush(critic)
        episode = {
            "episode": e,
            "global_step": global_step - 1,
            "steps": step,
            "return": ret,
            "score": float(d4rl_score(spec.env_id, ret)),
            "shifted_fraction": shifted_steps / step,
            "updates": len(updates),
            "gradient_steps": sum(u["gradient_steps"] for u in updates),
        }
        result.episodes.append(episode)
        if recorder:
            recorder.episode(episode, {k: np.asarray(v) for k, v in log.columns.items()}, updates)
    return result
