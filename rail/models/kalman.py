"""A state estimator for noisy observations: an extended Kalman filter whose process model is the robot's
kinematics where they are exact and a learned dynamics model elsewhere, or the robot's simulator (issue 15).

The state is the observation vector x. Each step, with the action a the policy took:
- the learned dims (velocities, and any position without a velocity) move by the model: x'_m = x_m + Δ̂(x, a);
- each kinematic position q with velocity v moves by the trapezoid rule: q' = q + dt (v + v') / 2, which
  MuJoCo's integrator obeys to ≈ 1e-4 per step on Hopper (unless the observed velocity is clipped);
- the observation is x' + N(0, diag(r)). r is not given: each r_i is estimated from its dim's innovations
  (Mehra's adaptive filtering), so neither σ nor the noise's shape (`raw` or `std`) is assumed. (A probe may
  tell the filter r, `told_noise`, to measure what estimating it costs; no method does.)
The process noise of each dim is the model's own error on clean held-out transitions, so the filter trusts
the model exactly as much as it has earned. Batched over (N seeds, B episodes); numpy, float64.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from rail.data.offline import OfflineData
from rail.envs import make_env
from rail.errors import RailError
from rail.models.dynamics import EPS, DynamicsModel, select_dynamics
from rail.models.kernels import PAIR_JITTER, ekf_row_step, posterior_pairs_row, relu_mlp_jacobian_row
from rail.models.nets import read_model, save_model, write_payload


class Process(abc.ABC):
    """The process model: Δ̂ of the learned dims and its Jacobian in x."""

    @abc.abstractmethod
    def __call__(self, x: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batched: x (N, B, d), a (N, B, act) -> (N, B, m), (N, B, m, d)."""

    def row(self, x: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One episode's x (d,), a (act,) -> (m,), (m, d): the online loop's case."""
        delta, jac = self(x[None, None], a[None, None])
        return delta[0, 0], jac[0, 0]


@dataclass(frozen=True)
class Structure:
    """What the filter knows of the env and of its model's errors, all measured on clean offline data."""

    dt: float
    pos: np.ndarray  # obs index of each kinematic position
    vel: np.ndarray  # obs index of its velocity (a learned dim)
    learned: np.ndarray  # obs dims the process model predicts; every dim that is not in `pos`
    q_kin: np.ndarray  # (len(pos),) variance of the trapezoid rule's error per step
    q_kin_clipped: np.ndarray  # (len(pos),) the same where a velocity is at its clip
    v_clip: np.ndarray  # (len(pos),) the observed velocity's clip (inf when not clipped)
    q_learned: np.ndarray  # (N, len(learned)) variance of each model's Δ̂ error per step
    prior_mean: np.ndarray  # (d,) the episodes' first observation: mean
    prior_var: np.ndarray  # (d,) and variance


class KalmanEstimator:
    """reset(first noisy observations) -> estimates; step(actions taken, next noisy observations) -> estimates.
    `min_rate`: the slowest rate at which the noise estimate keeps following the innovations; `q_scale`: the
    factor on every measured process-noise variance; `told_noise`: the noise variance per dim, which the
    filter then uses instead of estimating it (a probe's control: the protocol's filter is told nothing)."""

    def __init__(
        self,
        structure: Structure,
        process: Process,
        *,
        min_rate: float = 0.01,
        q_scale: float = 1.0,
        told_noise: np.ndarray | None = None,
    ) -> None:
        self.s, self.process, self.min_rate, self.q_scale = structure, process, min_rate, q_scale
        self.told_noise = told_noise
        d = len(structure.prior_mean)
        self.eye = np.eye(d)
        # ∂q'/∂x of q' = q + dt (v + v') / 2 with v' = v + Δ̂_v(x): e_q + dt e_v, plus dt/2 ∂Δ̂_v/∂x each step
        self.kin_rows = np.zeros((len(structure.pos), d))
        self.kin_rows[np.arange(len(structure.pos)), structure.pos] = 1.0
        self.kin_rows[np.arange(len(structure.pos)), structure.vel] += structure.dt
        self.vel_in_learned = np.searchsorted(structure.learned, structure.vel)

    def reset(self, obs: np.ndarray) -> np.ndarray:
        """The first estimate: the data's start distribution fused with the first observation. The noise
        variance of every dim starts from how far the observation lies from that distribution, pooled over
        dims (the distribution's own spread is small next to the noise)."""
        s = self.s
        if self.told_noise is not None:
            self.noise = np.broadcast_to(self.told_noise, obs.shape).astype(np.float64)
        else:
            pooled = np.maximum(((obs - s.prior_mean) ** 2 - s.prior_var).mean(-1), 1e-12)
            self.noise = np.repeat(pooled[..., None], obs.shape[-1], -1)
        self.t = 1
        gain = s.prior_var / (s.prior_var + self.noise)
        self.x = s.prior_mean + gain * (obs - s.prior_mean)
        self.P = ((1 - gain) * s.prior_var)[..., None] * self.eye
        self.q = np.zeros(obs.shape)  # the process noise; the kinematic part changes at velocity clips
        self.q[..., s.learned] = self.q_scale * s.q_learned[:, None, :]
        return self.x.copy()

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
        """The estimates after `action` led to `obs`; rows where `alive` is False (ended episodes) are kept."""
        if self.x.shape[:2] == (1, 1):  # one episode (the online loop's): one compiled call, not dozens
            return self._step_row(action[0, 0], obs[0, 0], alive is None or bool(alive[0, 0]))
        s, x = self.s, self.x
        delta, jac = self.process(x, action)
        x_pred = x.copy()
        x_pred[..., s.learned] += delta
        F = np.broadcast_to(self.eye, self.P.shape).copy()
        F[..., s.learned, :] += jac
        v, v_next = x[..., s.vel], x_pred[..., s.vel]
        x_pred[..., s.pos] = x[..., s.pos] + s.dt / 2 * (v + v_next)
        F[..., s.pos, :] = self.kin_rows + s.dt / 2 * jac[..., self.vel_in_learned, :]
        clipped = np.maximum(np.abs(v), np.abs(v_next)) >= s.v_clip - 3 * np.sqrt(self.noise[..., s.vel])
        P_pred = F @ self.P @ np.swapaxes(F, -1, -2)
        self.q[..., s.pos] = self.q_scale * np.where(clipped, s.q_kin_clipped, s.q_kin)
        P_pred += self.q[..., None] * self.eye
        innovation = obs - x_pred
        usable = np.ones(x.shape, dtype=bool)
        usable[..., s.pos] = ~clipped
        if alive is not None:
            usable &= alive[..., None]
        self._update_noise(innovation, np.diagonal(P_pred, axis1=-2, axis2=-1), usable)
        S = P_pred + np.maximum(self.noise, 1e-12)[..., None] * self.eye
        K = np.swapaxes(np.linalg.solve(S, P_pred), -1, -2)  # P S⁻¹, both symmetric
        P = P_pred - K @ P_pred
        x_new, P_new = x_pred + (K @ innovation[..., None])[..., 0], (P + np.swapaxes(P, -1, -2)) / 2
        if alive is not None:
            x_new, P_new = (
                np.where(alive[..., None], x_new, x),
                np.where(alive[..., None, None], P_new, self.P),
            )
        self.x, self.P = x_new, P_new
        return self.x.copy()

    def _step_row(self, action: np.ndarray, obs: np.ndarray, alive: bool) -> np.ndarray:
        """`step` for one episode in compiled kernels; equal to it to float32 rounding (tested)."""
        s = self.s
        self.t += 1
        if alive:
            x = self.x[0, 0]
            delta, jac = self.process.row(x, action)
            x_new, P_new = ekf_row_step(
                x, self.P[0, 0], self.noise[0, 0], self.q[0, 0], self._rate(), delta, jac,
                obs.astype(np.float64), s.learned, s.pos, s.vel, self.vel_in_learned, self.kin_rows, s.dt,
                s.q_kin, s.q_kin_clipped, s.v_clip, self.q_scale,
            )  # fmt: skip
            self.x, self.P = x_new[None, None], P_new[None, None]
        return self.x.copy()

    def _update_noise(self, innovation: np.ndarray, predicted_var: np.ndarray, usable: np.ndarray) -> None:
        """E[ν_i²] = P_pred,ii + r_i for every dim i: r_i is a running mean of ν_i² − P_pred,ii over the usable
        steps (not at a velocity clip, episode not ended), the mean of all steps so far until it moves at
        `min_rate`. No shape of the noise is assumed: `raw` (isotropic) and `std` (∝ D_O's spread) alike."""
        self.t += 1
        rate = self._rate()
        sample = np.maximum(innovation**2 - predicted_var, 0.0)
        self.noise = np.where(usable, (1 - rate) * self.noise + rate * sample, self.noise)

    def _rate(self) -> float:
        """How far this step's innovations move the noise estimate: not at all where the filter is told it."""
        return 0.0 if self.told_noise is not None else max(1.0 / self.t, self.min_rate)


def observed_positions(env: Any) -> int:
    """How many leading qpos entries the observation leaves out (the root's x, or x and y), for a MuJoCo env
    whose observation starts with qpos[skip:] then qvel (possibly clipped). Checked on the env's current
    state, else a RailError."""
    base = env.unwrapped
    model, data = base.model, base.data
    obs = base._get_obs()  # what the policy sees, checked against the simulator's own arrays
    skips = [k for k in range(model.nq + 1) if np.allclose(obs[: model.nq - k], data.qpos[k:])]
    n_pos = model.nq - skips[0] if skips else 0
    velocities = obs[n_pos : n_pos + model.nv]
    bound = np.abs(velocities).max(initial=0.0)  # a clip, if the env clips them, leaves the rest equal
    if not skips or not np.allclose(velocities, np.clip(data.qvel, -bound, bound)):
        raise RailError(
            f"{env.spec.id}: its observation is not (qpos[k:], qvel, ...), the layout the Kalman estimator needs"
        )
    return skips[0]


def kinematic_pairs(env: Any) -> tuple[np.ndarray, np.ndarray]:
    """(obs index of each position, obs index of its velocity): every slide and hinge joint, and a free joint's
    translation (its velocity is in the world frame; its quaternion is not a position the rule applies to)."""
    skip = observed_positions(env)
    model = env.unwrapped.model
    n_pos = model.nq - skip
    joint = mujoco.mjtJoint
    width = {int(joint.mjJNT_FREE): 3, int(joint.mjJNT_SLIDE): 1, int(joint.mjJNT_HINGE): 1}
    pos, vel = [], []
    for j in range(model.njnt):
        q, v = model.jnt_qposadr[j], model.jnt_dofadr[j]
        for i in range(width.get(int(model.jnt_type[j]), 0)):
            if q + i >= skip:
                pos.append(q + i - skip)
                vel.append(n_pos + v + i)
    return np.array(pos, dtype=np.int64), np.array(vel, dtype=np.int64)


class LearnedProcess(Process):
    """The learned dims' Δ̂ and its Jacobian in s, from a stacked DynamicsModel, in numpy: the forward pass,
    then the chain of weights and ReLU masks walked back from the kept outputs (StackedMLP.jacobian's). One
    row (a stack of one model, the online loop's case) goes through a compiled kernel."""

    def __init__(self, model: DynamicsModel, dims: np.ndarray) -> None:
        layers = [(w.astype(np.float64), b.astype(np.float64)) for w, b in model.net.numpy_layers()]
        stats = {k: v.detach().numpy().astype(np.float64) for k, v in model.named_buffers()}
        self.in_shift = np.concatenate([stats["s_shift"], stats["a_shift"]])
        self.in_scale = np.concatenate([stats["s_scale"], stats["a_scale"]]) + EPS
        self.out_scale = ((stats["out_scale"] + EPS) * stats["mask"])[dims]
        self.out_shift = (stats["out_shift"] * stats["mask"])[dims]
        self.hidden = layers[:-1]
        self.w_out, self.b_out = layers[-1][0][:, :, dims], layers[-1][1][:, :, dims]
        self.n_obs = model.obs_dim

    @functools.cached_property
    def _row_factors(self) -> tuple[tuple, tuple, tuple]:
        """Model 0's layers for `row` (a stack of one): float32 (as trained), the output's scale and shift
        folded into the last layer, the input's z-scoring into the back chain's first factor (the forward
        pass z-scores in float64: no cancellation). Built on the first row, not for batched stacks."""
        f32 = functools.partial(np.ascontiguousarray, dtype=np.float32)
        folded = [(w[0], b[0, 0]) for w, b in self.hidden]
        folded.append((self.w_out[0] * self.out_scale, self.b_out[0, 0] * self.out_scale + self.out_shift))
        chain = [folded[0][0] / self.in_scale[:, None], *(w for w, _ in folded[1:])]
        weights, biases = tuple(f32(w) for w, _ in folded), tuple(f32(b) for _, b in folded)
        return weights, biases, tuple(f32(w.T) for w in chain)

    def __call__(self, x: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = (np.concatenate([x, a], -1) - self.in_shift) / self.in_scale
        masks = []
        for w, b in self.hidden:
            h = np.maximum(np.matmul(h, w) + b, 0.0)
            masks.append(h > 0)
        delta = (np.matmul(h, self.w_out) + self.b_out) * self.out_scale + self.out_shift
        w_out = self.w_out
        g = np.broadcast_to(np.swapaxes(w_out, 1, 2)[:, None], (*x.shape[:2], w_out.shape[2], w_out.shape[1]))
        for (w, _), mask in zip(reversed(self.hidden), reversed(masks), strict=True):
            g = np.matmul(g * mask[:, :, None], np.swapaxes(w, 1, 2)[:, None])
        return delta, g[..., : self.n_obs] / self.in_scale[: self.n_obs] * self.out_scale[:, None]

    def row(self, x: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = ((np.concatenate([x, a]) - self.in_shift) / self.in_scale).astype(np.float32)
        delta, jac = relu_mlp_jacobian_row(h, *self._row_factors, self.n_obs)
        return delta.astype(np.float64), jac.astype(np.float64)


SIMULATOR_STEP = 1e-4  # the forward-difference step of the simulator's Jacobian, in observation units


class Simulator:
    """An env's own MuJoCo model (the robot's model, as its MJCF would give it on a real robot), stepped from
    the state an observation encodes. The positions the observation leaves out (the root's x, y) are set to
    0: on flat ground the dynamics do not depend on them."""

    def __init__(self, env_id: str) -> None:
        env = make_env(env_id)
        env.reset(seed=0)
        self.env_id, self.skip, self.base = env_id, observed_positions(env), env.unwrapped
        model = self.base.model
        self.n_pos = model.nq - self.skip
        self.n_state = self.n_pos + model.nv  # observed dims past these (contact forces) are outputs

    def next_obs(self, x: np.ndarray, a: np.ndarray) -> np.ndarray:
        model, data = self.base.model, self.base.data
        mujoco.mj_resetData(model, data)  # no warm start carried between calls: a function of (x, a) alone
        data.qpos[self.skip :], data.qvel[:] = x[: self.n_pos], x[self.n_pos : self.n_state]
        mujoco.mj_normalizeQuat(model, data.qpos)
        data.ctrl[:] = a
        mujoco.mj_step(model, data, nstep=self.base.frame_skip)
        mujoco.mj_rnePostConstraint(model, data)  # as the env's own step does (contact forces)
        return self.base._get_obs()


class SimulatorProcess(Process):
    """The simulator as the process model of `n_seeds` policies: Δ of `dims` over one env step and its
    Jacobian in the observation by forward differences."""

    def __init__(self, env_id: str, dims: np.ndarray, n_seeds: int) -> None:
        self.sim, self.dims, self.n_seeds, self.eye = Simulator(env_id), dims, n_seeds, np.eye(len(dims))

    def __call__(self, x: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sim, dims = self.sim, self.dims
        if x.shape[0] != self.n_seeds:
            raise RailError(
                f"{sim.env_id} simulator estimator: {x.shape[0]} seeds, it was built for {self.n_seeds}"
            )
        delta, jac = np.zeros((*x.shape[:2], len(dims))), np.zeros((*x.shape[:2], len(dims), x.shape[-1]))
        for k, e in np.ndindex(*x.shape[:2]):
            now = sim.next_obs(x[k, e], a[k, e])[dims]
            delta[k, e] = now - x[k, e, dims]
            for j in range(sim.n_state):
                moved = x[k, e].copy()
                moved[j] += SIMULATOR_STEP
                jac[k, e, :, j] = (sim.next_obs(moved, a[k, e])[dims] - now) / SIMULATOR_STEP
            jac[k, e][:, dims] -= self.eye  # Δ = x' − x on the dims it predicts
        return delta, jac


def _simulator_error(env_id: str, data: OfflineData, rows: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """(len(dims),) mean squared error of the simulator's Δ on the transitions in `rows`."""
    sim, idx = Simulator(env_id), np.flatnonzero(rows)
    obs, action = data.obs.astype(np.float64), data.action.astype(np.float64)
    predicted = np.array([sim.next_obs(obs[i], action[i])[dims] for i in idx])
    return ((data.next_obs[idx][:, dims] - predicted) ** 2).mean(0) if len(idx) else np.zeros(len(dims))


def fit_kalman(
    data: OfflineData,
    train: np.ndarray,
    model: DynamicsModel | None,
    *,
    min_rate: float,
    q_scale: float = 1.0,
    n_seeds: int = 1,
) -> KalmanSpec:
    """The estimator of `data`'s env with `model` as its process model, or with the env's simulator when
    `model` is None (for `n_seeds` policies). What it needs besides, from clean transitions: the kinematic
    pairs and their clips, each dim's error per step (the trapezoid rule's on the `train` rows, the process
    model's on the others, which a learned model did not learn from) and the episodes' start distribution
    (on `train`)."""
    env = make_env(data.env_id)
    env.reset(seed=0)
    if data.obs.shape[1] != env.observation_space.shape[0]:
        raise RailError(
            f"{data.folder}: observations of {data.obs.shape[1]} dims, {data.env_id}'s have "
            f"{env.observation_space.shape[0]} (rebuild the data set with `rail demos`)"
        )
    pos, vel = kinematic_pairs(env)
    dt = float(env.unwrapped.dt)
    learned = np.setdiff1d(np.arange(data.obs.shape[1]), pos)
    s, s_next = data.obs[train].astype(np.float64), data.next_obs[train].astype(np.float64)
    residual = s_next[:, pos] - s[:, pos] - dt / 2 * (s[:, vel] + s_next[:, vel])
    peak = np.abs(data.obs[:, vel]).max(0)
    at_peak = (np.abs(data.obs[:, vel]) >= peak - 1e-6).sum(0)
    # many rows exactly at the peak (Hopper's foot: 8 %): the env clips there
    v_clip = np.where((at_peak >= 10) & (at_peak > 1e-3 * len(data)), peak, np.inf)
    clipped = np.maximum(np.abs(s[:, vel]), np.abs(s_next[:, vel])) >= v_clip - 1e-6
    q_kin = _masked_mean(residual**2, ~clipped)
    first = s[_starts(data, train)]  # each training episode's first observation
    structure = Structure(
        dt=dt,
        pos=pos,
        vel=vel,
        learned=learned,
        q_kin=q_kin,
        q_kin_clipped=np.where(clipped.any(0), _masked_mean(residual**2, clipped), q_kin),
        v_clip=v_clip,
        q_learned=(
            np.tile(_simulator_error(data.env_id, data, ~train, learned), (n_seeds, 1))
            if model is None
            else _model_error(model, data, ~train, learned)
        ),
        prior_mean=first.mean(0),
        prior_var=first.var(0),
    )
    return KalmanSpec(structure, model, min_rate, q_scale, simulator=data.env_id if model is None else "")


def _starts(data: OfflineData, rows: np.ndarray) -> np.ndarray:
    """Which of the selected rows open their episode (indices into data.obs[rows])."""
    first = np.r_[True, data.episode[1:] != data.episode[:-1]]
    return first[rows]


def _model_error(model: DynamicsModel, data: OfflineData, rows: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """(N, len(dims)) mean squared error of each model's Δ̂ on the transitions in `rows`."""
    process = LearnedProcess(model, dims)
    n, idx = model.net.n_models, np.flatnonzero(rows)
    total = np.zeros((n, len(dims)))
    for i in range(0, len(idx), 4096):
        r = idx[i : i + 4096]
        x = np.broadcast_to(data.obs[r].astype(np.float64), (n, len(r), data.obs.shape[1]))
        a = np.broadcast_to(data.action[r].astype(np.float64), (n, len(r), data.action.shape[1]))
        delta = process(x, a)[0]
        total += ((data.next_obs[r][:, dims] - data.obs[r][:, dims] - delta) ** 2).sum(1)
    return total / max(len(idx), 1)


def _masked_mean(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return np.where(mask, x, 0.0).sum(0) / np.maximum(mask.sum(0), 1)


@dataclass(frozen=True)
class KalmanSpec:
    """A fitted estimator: what starts a filter for every episode of an evaluation."""

    structure: Structure
    dynamics: DynamicsModel | None  # one model per seed: seed k's policy acts on seed k's estimates
    min_rate: float = 0.01
    q_scale: float = 1.0
    simulator: str = ""  # the env whose MuJoCo model is the process model, where `dynamics` is None
    told_noise: np.ndarray | None = None  # probes only: r per dim, given instead of estimated
    posterior_spread: float = 0.0  # > 0: the policy acts on points of its posterior, widened by this factor
    posterior_pairs: int = 0  # with a spread: 0 acts on the cubature points, m > 0 on m drawn pairs per step

    def input_dim(self, obs_dim: int) -> int:
        return obs_dim  # the policy acts on estimates of the state

    def for_seed(self, k: int) -> KalmanSpec:
        """Seed k's estimator as a stack of one (the online phase deploys one seed at a time)."""
        structure = dataclasses.replace(self.structure, q_learned=self.structure.q_learned[k : k + 1])
        dynamics = select_dynamics(self.dynamics, k) if self.dynamics is not None else None
        return dataclasses.replace(self, structure=structure, dynamics=dynamics)

    def start(self) -> KalmanEstimator | PosteriorPoints | PosteriorPairs:
        learned = self.structure.learned
        process = (
            LearnedProcess(self.dynamics, learned)
            if self.dynamics is not None
            else SimulatorProcess(self.simulator, learned, len(self.structure.q_learned))
        )
        filtering = KalmanEstimator(
            self.structure, process, min_rate=self.min_rate, q_scale=self.q_scale, told_noise=self.told_noise
        )
        if self.posterior_spread <= 0:
            return filtering
        if self.posterior_pairs > 0:
            return PosteriorPairs(filtering, self.posterior_spread, self.posterior_pairs)
        return PosteriorPoints(filtering, self.posterior_spread)


class _OnPosterior(abc.ABC):
    """A filter whose reset and step hand the policy points of its posterior N(x̂, c²P), (N, B, K, d): the
    evaluation averages the policy's actions over them."""

    def __init__(self, filtering: KalmanEstimator, spread: float) -> None:
        self.filtering, self.spread = filtering, spread

    def reset(self, obs: np.ndarray) -> np.ndarray:
        return self._points(self.filtering.reset(obs))

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
        return self._points(self.filtering.step(action, obs, alive))

    def _points(self, x: np.ndarray) -> np.ndarray:
        """x̂ ± each offset, the offsets (N, B, K/2, d) scaled to the widened posterior."""
        offsets = self._offsets(x, self.filtering.P)
        return np.concatenate([x[..., None, :] + offsets, x[..., None, :] - offsets], -2)

    @abc.abstractmethod
    def _offsets(self, x: np.ndarray, P: np.ndarray) -> np.ndarray: ...


class PosteriorPoints(_OnPosterior):
    """A filter whose policy acts on its posterior N(x̂, P) rather than on x̂: reset and step give the 2d
    cubature points x̂ ± c √d s_j (s_j = √λ_j u_j, P's principal axes), (N, B, 2d, d), and the evaluation
    averages the policy's actions over them, E[μ(x)] for μ(x̂): the action that errs least, in expectation,
    from the expert's at a state the filter is unsure of. c = `spread`; 1 is the posterior's own width, more
    widens it where the filter is overconfident."""

    def _offsets(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        return np.swapaxes(principal_roots(P), -1, -2) * (self.spread * np.sqrt(x.shape[-1]))


class PosteriorPairs(_OnPosterior):
    """The same average from 2m points instead of 2d (the online budget): m antithetic pairs x̂ ± c L ξ_i,
    L P's Cholesky factor and ξ_i ~ N(0, I) drawn afresh each step, (N, B, 2m, d). Each step's average is
    an unbiased estimate of E_{N(x̂, c²P)}[μ] whose first-order error cancels within a pair, so what is left
    of the draw is the curvature's share, and the closed loop averages it over steps. Any root of P gives the
    same N(0, P) draws; Cholesky's is the cheapest (3 against 14–70 µs for eigh, d = 11–27). The draws are
    seeded: an evaluation gives the same actions each time."""

    def __init__(self, filtering: KalmanEstimator, spread: float, pairs: int, seed: int = 0) -> None:
        super().__init__(filtering, spread)
        self.pairs, self.rng = pairs, np.random.default_rng(seed)

    def _points(self, x: np.ndarray) -> np.ndarray:
        if x.shape[:2] != (1, 1):
            return super()._points(x)
        # one episode (the online loop's): one compiled call, the same draws and points as the batched path
        draws = self.rng.standard_normal((self.pairs, x.shape[-1]))
        return posterior_pairs_row(x[0, 0], self.filtering.P[0, 0], draws, self.spread)[None, None]

    def _offsets(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        draws = self.rng.standard_normal((*x.shape[:-1], self.pairs, x.shape[-1]))
        jitter = PAIR_JITTER * np.diagonal(P, axis1=-2, axis2=-1).max(-1)
        roots = np.linalg.cholesky(P + jitter[..., None, None] * np.eye(x.shape[-1]))
        return np.einsum("...ij,...mj->...mi", roots, draws) * self.spread


def principal_roots(P: np.ndarray) -> np.ndarray:
    """R with R Rᵀ = P whose columns are P's principal axes √λ_j u_j (eigh; a PSD P's rounding-negative
    eigenvalues count as 0)."""
    w, v = np.linalg.eigh(P)
    return v * np.sqrt(np.maximum(w, 0.0))[..., None, :]


def save_kalman(path: Path, spec: KalmanSpec) -> None:
    fields = {
        f.name: np.asarray(getattr(spec.structure, f.name)).tolist() for f in dataclasses.fields(Structure)
    }
    extra = {
        "structure": fields,
        "min_rate": spec.min_rate,
        "q_scale": spec.q_scale,
        "posterior_spread": spec.posterior_spread,
        "posterior_pairs": spec.posterior_pairs,
    }
    if spec.dynamics is not None:
        save_model(path, spec.dynamics, extra)
    else:  # the simulator is rebuilt from its env
        write_payload(
            path,
            {"class": "Simulator", "kwargs": {}, "state": {}, "extra": extra | {"simulator": spec.simulator}},
        )


def load_kalman(path: Path, *, obs_dim: int, act_dim: int, seeds: list[int]) -> KalmanSpec:
    """A saved estimator, which must fit the data (dims) and the policies it serves (one model per seed)."""
    payload = read_model(path)
    if payload["class"] not in ("DynamicsModel", "Simulator") or "structure" not in payload["extra"]:
        raise RailError(f"{path}: not a Kalman estimator file (rerun `dvc repro`)")
    extra = payload["extra"]
    structure = Structure(**{k: (v if k == "dt" else np.asarray(v)) for k, v in extra["structure"].items()})
    model = None
    if payload["class"] == "DynamicsModel":
        model = DynamicsModel(**payload["kwargs"])
        model.check_dims(obs_dim, act_dim, seeds, str(path))
        model.load_state_dict(payload["state"])
    elif (len(structure.prior_mean), len(structure.q_learned)) != (obs_dim, len(seeds)):
        raise RailError(
            f"{path}: a simulator estimator for {len(structure.prior_mean)} observation dims and "
            f"{len(structure.q_learned)} seeds, the policy has {obs_dim} and {len(seeds)} (rerun `dvc repro`)"
        )
    # a file from before the process-noise scale or the posterior's points has none: 1, 0, 0
    return KalmanSpec(
        structure,
        model,
        extra["min_rate"],
        extra.get("q_scale", 1.0),
        extra.get("simulator", ""),
        posterior_spread=extra.get("posterior_spread", 0.0),
        posterior_pairs=extra.get("posterior_pairs", 0),
    )
