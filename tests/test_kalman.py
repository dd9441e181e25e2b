"""The Kalman state estimator (issue 15): the filter on a linear system with a known answer, the MuJoCo
layout it reads, its numpy process model against torch, its file, and the evaluation hook."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg
import torch

from rail.errors import RailError
from rail.evaluation import evaluate_policy
from rail.models.dynamics import DynamicsModel, select_dynamics
from rail.models.kalman import (
    KalmanEstimator,
    KalmanSpec,
    LearnedProcess,
    PosteriorPairs,
    Process,
    Simulator,
    SimulatorProcess,
    Structure,
    kinematic_pairs,
    load_kalman,
    save_kalman,
)
from rail.models.nets import digest
from tests.conftest import small_policy

DT, OMEGA2, DAMPING = 0.05, 4.0, 0.5  # a damped spring: v' = v − (ω² q + c v) dt, q' = q + dt (v + v') / 2
A = np.array([[-OMEGA2 * DT, -DAMPING * DT]])  # ∂Δv/∂(q, v)
Q_POS, Q_VEL, SIGMA = 1e-6, 4e-4, 0.1


class Spring(Process):
    def __call__(self, x: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x @ A.T, np.broadcast_to(A, (*x.shape[:-1], *A.shape))


spring = Spring()


def spring_structure(n_models: int = 1, measured: float = 1.0) -> Structure:
    """The spring's structure, its process noise measured `measured` times the true one."""
    return Structure(
        dt=DT,
        pos=np.array([0]),
        vel=np.array([1]),
        learned=np.array([1]),
        q_kin=np.array([Q_POS * measured]),
        q_kin_clipped=np.array([Q_POS * measured]),
        v_clip=np.array([np.inf]),
        q_learned=np.full((n_models, 1), Q_VEL * measured),
        prior_mean=np.zeros(2),
        prior_var=np.array([1e-4, 1e-4]),
    )


@pytest.mark.parametrize(
    ("sigma", "q_scale", "told"),
    [
        ((SIGMA, SIGMA), 1.0, False),
        ((0.05, 0.2), 1.0, False),
        ((SIGMA, SIGMA), 4.0, False),
        ((0.05, 0.2), 1.0, True),
    ],
    ids=["isotropic", "per-dim", "process-noise-scaled", "told-the-noise"],
)
def test_on_a_linear_system_the_filter_reaches_the_riccati_solution_and_its_errors_match_it(
    sigma: tuple[float, float], q_scale: float, told: bool
) -> None:
    """The model is the system's own, so the EKF is the Kalman filter: its covariance converges to the
    discrete algebraic Riccati equation's, the errors it makes have that covariance, and σ is found (or,
    told, kept). With the process noise measured 1/q_scale of the truth, q_scale restores it."""
    rng = np.random.default_rng(0)
    runs, steps = 200, 1500
    x = rng.normal(0, 1e-2, (1, runs, 2))
    told_noise = np.square(sigma) if told else None
    kf = KalmanEstimator(
        spring_structure(measured=1 / q_scale), spring, q_scale=q_scale, told_noise=told_noise
    )
    est = kf.reset(x + rng.normal(0, 1, x.shape) * np.array(sigma))
    errors = []
    for t in range(steps):
        delta = spring(x, None)[0][..., 0]
        v_next = x[..., 1] + delta
        q_next = x[..., 0] + DT / 2 * (x[..., 1] + v_next)
        x = np.stack([q_next, v_next], -1) + rng.normal(0, 1, x.shape) * np.sqrt([Q_POS, Q_VEL])
        est = kf.step(np.zeros((1, runs, 1)), x + rng.normal(0, 1, x.shape) * np.array(sigma))
        if t >= steps // 2:
            errors.append(est - x)
    F = np.array([[1 + DT / 2 * A[0, 0], DT + DT / 2 * A[0, 1]], [A[0, 0], 1 + A[0, 1]]])
    prior = scipy.linalg.solve_discrete_are(
        F.T, np.eye(2), np.diag([Q_POS, Q_VEL]), np.diag(np.square(sigma))
    )
    posterior = prior - prior @ np.linalg.solve(prior + np.diag(np.square(sigma)), prior)
    np.testing.assert_allclose(np.sqrt(kf.noise.mean((0, 1))), sigma, rtol=0.03)  # each dim's noise found
    np.testing.assert_allclose(kf.P.mean((0, 1)), posterior, rtol=0.1, atol=1e-7)
    e = np.concatenate(errors, 1).reshape(-1, 2)
    np.testing.assert_allclose(e.T @ e / len(e), posterior, rtol=0.1, atol=2e-6)
    assert posterior[0, 0] < 0.25 * sigma[0] ** 2  # far sharper than one observation: the point of it


def test_an_ended_episode_keeps_its_estimate() -> None:
    kf = KalmanEstimator(spring_structure(), spring)
    kf.reset(np.zeros((1, 2, 2)))
    before = kf.x.copy()
    after = kf.step(np.zeros((1, 2, 1)), np.ones((1, 2, 2)), alive=np.array([[True, False]]))
    np.testing.assert_array_equal(after[0, 1], before[0, 1])
    assert not np.allclose(after[0, 0], before[0, 0])


@pytest.mark.parametrize(
    ("env_id", "pos", "vel"),
    [
        ("Hopper-v5", [0, 1, 2, 3, 4], [6, 7, 8, 9, 10]),  # x is not observed: z, then the angles
        ("Ant-v5", [0, *range(5, 13)], [15, *range(19, 27)]),  # z pairs with the free joint's z velocity
        ("InvertedPendulum-v5", [0, 1], [2, 3]),  # nothing excluded
    ],
)
def test_the_kinematic_pairs_are_read_from_the_simulator(env_id: str, pos: list[int], vel: list[int]) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    got_pos, got_vel = kinematic_pairs(env)
    assert got_pos.tolist() == pos and got_vel.tolist() == vel


def test_an_observation_of_another_layout_is_refused() -> None:
    env = gym.make("Reacher-v5")  # cos and sin of the angles first
    env.reset(seed=0)
    with pytest.raises(RailError, match=r"Reacher-v5.*layout the Kalman estimator needs"):
        kinematic_pairs(env)


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Ant-v5"])  # Ant: 2 unobserved positions, a quaternion
def test_the_simulator_steps_exactly_from_the_state_an_observation_encodes(env_id: str) -> None:
    from rail.envs import make_env

    env = make_env(env_id)  # the project's Ant: 27 dims, no contact forces
    obs, _ = env.reset(seed=0)
    sim, rng = Simulator(env_id), np.random.default_rng(0)
    for _ in range(30):
        action = rng.uniform(-0.5, 0.5, env.action_space.shape)
        predicted = sim.next_obs(obs, action)
        obs, *_ = env.step(action)
        np.testing.assert_allclose(predicted, obs, rtol=0, atol=1e-9)  # unclipped: the step itself


def test_the_simulators_jacobian_is_its_own_difference_quotient() -> None:
    """Δ = x' − x on the predicted dims: the Jacobian holds ∂x'/∂x − I there, and 0 in the directions that
    are not state (Hopper has none, so every column is checked)."""
    env = gym.make("Hopper-v5")
    x, _ = env.reset(seed=0)
    x, a = x[None, None], np.full((1, 1, 3), 0.2)
    dims = np.arange(5, 11)
    process = SimulatorProcess("Hopper-v5", dims, n_seeds=1)
    delta, jac = process(x, a)
    for j in range(11):
        moved = x.copy()
        moved[..., j] += 1e-5
        np.testing.assert_allclose((process(moved, a)[0] - delta)[0, 0] / 1e-5, jac[0, 0, :, j], atol=2e-3)
    with pytest.raises(RailError, match="2 seeds, it was built for 1"):
        process(np.repeat(x, 2, 0), np.repeat(a, 2, 0))


def test_a_simulator_estimator_file_round_trips_and_refuses_other_seeds(tmp_path: Path) -> None:
    spec = KalmanSpec(spring_structure(2), None, min_rate=0.05, q_scale=0.3, simulator="Hopper-v5")
    path = tmp_path / "estimator.pt"
    save_kalman(path, spec)
    back = load_kalman(path, obs_dim=2, act_dim=1, seeds=[3, 4])
    assert back.dynamics is None and back.simulator == "Hopper-v5" and back.q_scale == 0.3
    np.testing.assert_array_equal(back.structure.q_learned, spec.structure.q_learned)
    with pytest.raises(RailError, match="simulator estimator for 2 observation dims and 2 seeds"):
        load_kalman(path, obs_dim=2, act_dim=1, seeds=[3])


def tiny_dynamics(seeds: list[int]) -> DynamicsModel:
    gen = np.random.default_rng(1)
    stats = {
        f"{k}_{p}": gen.uniform(0.5, 2, d)
        for k, d in (("s", 4), ("a", 2), ("out", 4))
        for p in ("shift", "scale")
    }
    return DynamicsModel(n_models=len(seeds), obs_dim=4, act_dim=2, hidden=[16, 8], seeds=seeds, **stats)


def test_the_numpy_process_and_its_jacobian_equal_the_torch_models() -> None:
    model = tiny_dynamics([0, 1])
    dims = np.array([1, 3])
    gen = torch.Generator().manual_seed(0)
    s, a = torch.randn(2, 5, 4, generator=gen), torch.randn(2, 5, 2, generator=gen)
    delta, jac = LearnedProcess(model, dims)(s.double().numpy(), a.double().numpy())
    with torch.no_grad():
        want_delta = model.residual(s, a)[..., dims]
        want_jac = model.jacobian(s, a)[0][..., dims, :]
    np.testing.assert_allclose(delta, want_delta.numpy(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(jac, want_jac.numpy(), rtol=1e-4, atol=1e-5)
    single = LearnedProcess(select_dynamics(model, 1), dims)  # one row: the compiled kernel, in float32
    for e in range(5):
        row_delta, row_jac = single.row(s[1, e].double().numpy(), a[1, e].double().numpy())
        np.testing.assert_allclose(row_delta, delta[1, e], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(row_jac, jac[1, e], rtol=1e-5, atol=1e-6)


# told: dim 3's variance is wide, so that the clip's margin (3 √r below v_clip) is reached, as when estimated
@pytest.mark.parametrize("told_noise", [None, np.array([0.25, 0.25, 0.25, 100.0])], ids=["estimated", "told"])
def test_one_episodes_compiled_step_equals_the_batched_filter(told_noise: np.ndarray | None) -> None:
    """The online loop's (1, 1) step runs compiled kernels (the process model in float32); a batch of two rows
    runs numpy. Row 0 of the batch and the single row agree to float32 rounding, through velocity clips and
    an ended episode; a told noise variance stays as told in both."""
    model = tiny_dynamics([0])
    structure = dataclasses.replace(
        spring_structure(),
        pos=np.array([0, 2]),
        vel=np.array([1, 3]),
        learned=np.array([1, 3]),
        q_kin=np.array([1e-6, 2e-6]),
        q_kin_clipped=np.array([1e-3, 2e-3]),
        v_clip=np.array([np.inf, 60.0]),  # the tiny model moves its velocity by tens per step
        q_learned=np.array([[4e-4, 3e-4]]),
        prior_mean=np.zeros(4),
        prior_var=np.full(4, 1e-2),
    )
    rng = np.random.default_rng(0)
    one, two = (
        KalmanEstimator(
            structure, LearnedProcess(model, structure.learned), q_scale=2.0, told_noise=told_noise
        )
        for _ in range(2)
    )
    obs = rng.normal(size=(1, 2, 4))
    np.testing.assert_array_equal(one.reset(obs[:, :1]), two.reset(obs)[:, :1])
    clipped = 0
    for t in range(60):
        a, obs = rng.normal(size=(1, 2, 2)), rng.normal(size=(1, 2, 4)) * 0.5
        alive = np.array([[t % 17 != 5, True]])
        x_one, x_two = one.step(a[:, :1], obs[:, :1], alive[:, :1]), two.step(a, obs, alive)
        np.testing.assert_allclose(x_one[0, 0], x_two[0, 0], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(one.P[0, 0], two.P[0, 0], rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose(one.noise[0, 0], two.noise[0, 0], rtol=1e-5, atol=1e-8)
        clipped += one.q[0, 0, 2] == 2 * 2e-3
    assert 0 < clipped < 60  # the clip's branch was taken, and not always
    if told_noise is not None:
        np.testing.assert_array_equal(one.noise[0, 0], told_noise)
        np.testing.assert_array_equal(two.noise, np.broadcast_to(told_noise, two.noise.shape))


def test_an_estimator_file_round_trips_and_refuses_other_seeds(tmp_path: Path) -> None:
    spec = KalmanSpec(
        spring_structure(2),
        tiny_dynamics([3, 4]),
        min_rate=0.05,
        q_scale=3.0,
        posterior_spread=1.5,
        posterior_pairs=2,
    )
    path = tmp_path / "estimator.pt"
    save_kalman(path, spec)
    back = load_kalman(path, obs_dim=4, act_dim=2, seeds=[3, 4])
    assert back.min_rate == 0.05 and back.q_scale == 3.0 and back.structure.dt == DT
    assert back.posterior_spread == 1.5 and back.posterior_pairs == 2
    np.testing.assert_array_equal(back.structure.q_learned, spec.structure.q_learned)
    assert np.isinf(back.structure.v_clip).all()
    with pytest.raises(RailError, match="seeds"):
        load_kalman(path, obs_dim=4, act_dim=2, seeds=[3])


class _Echo:
    """An estimator that hands the observation on: the evaluation must not change."""

    def start(self) -> _Echo:
        return self

    def reset(self, obs: np.ndarray) -> np.ndarray:
        return obs.copy()

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        return obs.copy()


def test_the_policy_acts_on_the_estimate() -> None:
    policy = small_policy(11, 3, 8, [0, 1])
    kw = dict(sigma=0.1, space="raw", obs_std=np.ones(11), episodes=2, seed=0)
    plain = evaluate_policy(policy, "Hopper-v5", **kw)
    np.testing.assert_array_equal(evaluate_policy(policy, "Hopper-v5", estimator=_Echo(), **kw), plain)


def follow_the_spring(points: Any) -> np.ndarray:
    """What a posterior rule hands the policy after 20 noisy steps of 3 random-walk episodes."""
    rng = np.random.default_rng(0)
    x = rng.normal(0, 1e-2, (1, 3, 2))
    seen = points.reset(x + rng.normal(0, SIGMA, x.shape))
    for _ in range(20):
        x = x + rng.normal(0, 1e-2, x.shape)
        seen = points.step(np.zeros((1, 3, 1)), x + rng.normal(0, SIGMA, x.shape))
    return seen


@pytest.mark.parametrize("spread", [1.0, 2.0])
def test_the_posterior_points_have_the_estimate_as_mean_and_the_widened_posterior_as_covariance(
    spread: float,
) -> None:
    from rail.models.kalman import PosteriorPoints

    points = PosteriorPoints(KalmanEstimator(spring_structure(), spring), spread)
    seen = follow_the_spring(points)
    filtering = points.filtering
    assert seen.shape == (1, 3, 4, 2)  # 2d points per episode
    np.testing.assert_allclose(seen.mean(2), filtering.x, atol=1e-12)
    offsets = seen - filtering.x[..., None, :]
    covariance = np.einsum("nbki,nbkj->nbij", offsets, offsets) / offsets.shape[2]
    np.testing.assert_allclose(covariance, spread**2 * filtering.P, rtol=1e-9, atol=1e-15)


def test_the_posterior_pairs_are_seeded_antithetic_draws_from_the_widened_posterior() -> None:
    from rail.models.kalman import PosteriorPairs, principal_roots

    def follow(pairs: int) -> tuple[PosteriorPairs, np.ndarray]:
        points = PosteriorPairs(KalmanEstimator(spring_structure(), spring), 1.5, pairs)
        return points, follow_the_spring(points)

    points, seen = follow(4000)
    P = points.filtering.P
    assert seen.shape == (1, 3, 8000, 2)  # 2m points per episode
    np.testing.assert_allclose(seen.mean(2), points.filtering.x, atol=1e-12)  # each pair's mean is x̂
    offsets = seen - points.filtering.x[..., None, :]
    covariance = np.einsum("nbki,nbkj->nbij", offsets, offsets) / offsets.shape[2]
    scale = 1.5**2 * P.diagonal(0, -2, -1).max()
    np.testing.assert_allclose(covariance, 1.5**2 * P, atol=0.1 * scale)  # 8000 draws: a few % off
    assert not np.allclose(covariance, 1.5**2 * P, atol=1e-6 * scale)  # drawn, not placed
    np.testing.assert_array_equal(follow(4000)[1], seen)  # seeded: the same draws every time
    roots = principal_roots(P)
    np.testing.assert_allclose(roots @ np.swapaxes(roots, -1, -2), P, rtol=1e-9, atol=1e-15)


def test_one_episodes_pairs_are_the_batched_ones_and_a_singular_posterior_still_draws() -> None:
    from rail.models.kalman import PosteriorPairs, _OnPosterior

    filtering = KalmanEstimator(spring_structure(), spring)
    x = filtering.reset(np.array([[[0.1, -0.2]]]))
    row, batched = (PosteriorPairs(filtering, 1.5, 3) for _ in range(2))
    np.testing.assert_allclose(row._points(x), _OnPosterior._points(batched, x), rtol=1e-12, atol=1e-15)
    filtering.P = np.array([[[[1.0, 1.0], [1.0, 1.0]]]])  # rank 1: no Cholesky factor without the jitter
    seen = PosteriorPairs(filtering, 1.0, 2000)._points(x)[0, 0] - x[0, 0]
    np.testing.assert_allclose(seen.T @ seen / len(seen), filtering.P[0, 0], atol=0.1)
    np.testing.assert_allclose(seen[:, 0], seen[:, 1], atol=1e-3)  # on its one axis, to √(1e-9) of P


def test_a_policy_on_points_acts_with_the_mean_of_its_actions_on_them() -> None:
    from rail.evaluation import actions_on

    points = np.random.default_rng(0).normal(size=(2, 3, 4, 5))  # (seeds, episodes, K, d)
    act = lambda x, t: np.tanh(x[..., :2]) * (t + 1)  # noqa: E731
    np.testing.assert_allclose(actions_on(act, points, 1), (np.tanh(points[..., :2]) * 2).mean(2))
    np.testing.assert_array_equal(actions_on(act, points[:, :, 0], 1), act(points[:, :, 0], 1))


def test_bc_kalman_posterior_is_bc_kalman_acting_on_its_posterior() -> None:
    from rail.config import PolicyConfig
    from rail.methods.offline import bc_kalman, bc_kalman_posterior, method_settings
    from rail.models.kalman import PosteriorPoints
    from tests.test_dynamics import synthetic, tiny_dynamics, training_set

    data = synthetic(obs_dim=11, act_dim=3)
    train = training_set(data, holdout=data.episode == 0)
    cfg = PolicyConfig(steps=6, batch_size=16, log_every=3, hidden=[16])
    kalman = {"dynamics": dataclasses.asdict(tiny_dynamics())}
    options = method_settings("bc-kalman-posterior", {"bc-kalman-posterior": {"kalman": kalman}})
    fitted = bc_kalman_posterior.fit(train, cfg, seeds=[0], weighting="sample", options=options, desc="p")
    base = bc_kalman.fit(train, cfg, seeds=[0], weighting="sample", options=options.kalman, desc="b")
    for name, value in base.policy.state_dict().items():
        torch.testing.assert_close(fitted.policy.state_dict()[name], value, rtol=0, atol=0)
    assert fitted.estimator.posterior_spread == 1.5 and base.estimator.posterior_spread == 0
    np.testing.assert_array_equal(fitted.estimator.structure.q_learned, base.estimator.structure.q_learned)
    assert isinstance(fitted.estimator.start(), PosteriorPoints)
    kw = dict(sigma=0.1, space="raw", obs_std=np.ones(11), episodes=2, seed=0)
    returns = evaluate_policy(fitted.policy, "Hopper-v5", estimator=fitted.estimator, **kw)
    assert returns.shape == (1, 2) and np.isfinite(returns).all()


def test_bc_kalman_is_bc_experts_policy_with_an_estimator_fitted_on_the_data() -> None:
    from rail.config import PolicyConfig
    from rail.methods.offline import bc_expert, bc_kalman, method_settings
    from tests.test_dynamics import synthetic, tiny_dynamics, training_set

    data = synthetic(obs_dim=11, act_dim=3)  # Hopper's dims: its kinematic pairs are the env's
    train = training_set(data, holdout=data.episode == 0)
    cfg = PolicyConfig(steps=6, batch_size=16, log_every=3, hidden=[16])
    options = method_settings("bc-kalman", {"bc-kalman": {"dynamics": dataclasses.asdict(tiny_dynamics())}})
    fitted = bc_kalman.fit(train, cfg, seeds=[0, 1], weighting="sample", options=options, desc="bc-kalman")
    plain = bc_expert.fit(train, cfg, seeds=[0, 1], weighting="sample", options=None, desc="bc-expert")
    for name, value in plain.policy.state_dict().items():
        torch.testing.assert_close(fitted.policy.state_dict()[name], value, rtol=0, atol=0)
    s = fitted.estimator.structure
    assert s.pos.tolist() == [0, 1, 2, 3, 4] and s.learned.tolist() == [5, 6, 7, 8, 9, 10]
    assert s.q_learned.shape == (2, 6) and np.isfinite(s.q_learned).all()
    assert np.isinf(s.v_clip).all()  # the synthetic velocities are not clipped
    starts = np.r_[True, data.episode[1:] != data.episode[:-1]] & (data.episode != 0)
    np.testing.assert_allclose(s.prior_mean, data.obs[starts].mean(0), rtol=1e-6)
    assert len(fitted.extra["kalman"]["model_error"]) == 2


def test_a_shared_process_model_is_the_one_the_method_would_train() -> None:
    from rail.methods.offline import bc_kalman, method_settings
    from rail.models.dynamics import fit_dynamics
    from tests.test_dynamics import synthetic, tiny_dynamics, training_set

    data = synthetic(obs_dim=11, act_dim=3)
    train = training_set(data, holdout=data.episode == 0)
    options = method_settings("bc-kalman", {"bc-kalman": {"dynamics": dataclasses.asdict(tiny_dynamics())}})
    own, _ = bc_kalman.fit_estimator(train, options, seeds=[0, 1], desc="own")
    model = fit_dynamics(train, options.dynamics, seeds=[0, 1], desc="grid", anneal=bc_kalman.FILTER_ANNEAL)
    given = dataclasses.replace(train, filter_dynamics=model)
    shared, _ = bc_kalman.fit_estimator(given, options, seeds=[0, 1], desc="shared")
    assert shared.dynamics is model
    np.testing.assert_array_equal(shared.structure.q_learned, own.structure.q_learned)  # bit for bit
    with pytest.raises(RailError, match="seeds"):
        bc_kalman.fit_estimator(given, options, seeds=[0], desc="other seeds")


def fit_ccil_kalman(name: str, **changes: Any) -> tuple[Any, Any, Any]:
    """Method `name` of the ccil-kalman family (tiny settings, `changes` on top) on synthetic data of Hopper's
    dims, seeds 0 and 1: (its Fitted, its TrainingSet, its settings)."""
    from rail.config import PolicyConfig
    from rail.methods.offline import fit, method_settings
    from tests.test_dynamics import synthetic, tiny_dynamics, training_set

    data = synthetic(obs_dim=11, act_dim=3)
    train = training_set(data, holdout=data.episode == 0)
    cfg = PolicyConfig(steps=6, batch_size=16, log_every=3, hidden=[16])
    tiny = dataclasses.asdict(tiny_dynamics())
    own = {"ccil": {"dynamics": {"Hopper-v5": tiny}}, "kalman": {"dynamics": tiny}, **changes}
    own = {k: v for k, v in own.items() if v is not None}  # a `None` change drops a group the method lacks
    options = method_settings(name, {name: own})
    return fit(name, train, cfg, seeds=[0, 1], options=options, desc=name), train, options


def test_ccil_kalman_is_ccils_policy_with_the_same_estimator() -> None:
    from rail.config import PolicyConfig
    from rail.methods.offline import ccil

    fitted, train, options = fit_ccil_kalman("ccil-kalman")
    cfg = PolicyConfig(steps=6, batch_size=16, log_every=3, hidden=[16])
    plain = ccil.fit(train, cfg, seeds=[0, 1], weighting="sample", options=options.ccil, desc="ccil")
    for name, value in plain.policy.state_dict().items():
        torch.testing.assert_close(fitted.policy.state_dict()[name], value, rtol=0, atol=0)
    assert fitted.extra["labels"] == plain.extra["labels"]  # CCIL's own measurements kept
    assert fitted.estimator.structure.q_learned.shape == (2, 6)
    assert len(fitted.extra["kalman"]["model_error"]) == 2


def test_ccil_kalman_posterior_pair_is_ccil_kalman_acting_on_one_drawn_pair_per_step() -> None:
    from rail.models.kalman import PosteriorPairs
    from tests.test_dynamics import tiny_dynamics

    tiny = dataclasses.asdict(tiny_dynamics())
    own = {"ccil": {"dynamics": {"Hopper-v5": tiny}}, "kalman": {"dynamics": tiny}}
    pair, _, _ = fit_ccil_kalman("ccil-kalman-posterior-pair", ccil=None, kalman=None, ccil_kalman=own)
    base, _, _ = fit_ccil_kalman("ccil-kalman")
    for name, value in base.policy.state_dict().items():
        torch.testing.assert_close(pair.policy.state_dict()[name], value, rtol=0, atol=0)
    assert (pair.estimator.posterior_spread, pair.estimator.posterior_pairs) == (1.5, 1)
    np.testing.assert_array_equal(pair.estimator.structure.q_learned, base.estimator.structure.q_learned)
    points = pair.estimator.start()
    assert isinstance(points, PosteriorPairs)
    assert points.reset(np.zeros((2, 3, 11))).shape == (2, 3, 2, 11)


def test_ccil_kalman_sim_is_ccils_policy_on_the_simulators_estimator() -> None:
    from rail.config import PolicyConfig
    from rail.methods.offline import ccil, needs_filter_dynamics

    fitted, train, options = fit_ccil_kalman("ccil-kalman-sim", kalman=None)
    cfg = PolicyConfig(steps=6, batch_size=16, log_every=3, hidden=[16])
    plain = ccil.fit(train, cfg, seeds=[0, 1], weighting="sample", options=options.ccil, desc="ccil")
    for name, value in plain.policy.state_dict().items():
        torch.testing.assert_close(fitted.policy.state_dict()[name], value, rtol=0, atol=0)
    spec = fitted.estimator
    assert (
        spec.dynamics is None
        and spec.simulator == "Hopper-v5"
        and spec.q_scale == options.process_noise_scale
    )
    q = spec.structure.q_learned  # the simulator's error on the held-out rows, the same for both seeds
    assert q.shape == (2, 6) and (q > 0).all() and (q[0] == q[1]).all()
    assert needs_filter_dynamics("ccil-kalman-sim", options) is None  # no process model to train


def test_data_of_other_dims_than_the_env_is_refused() -> None:
    from rail.models.kalman import fit_kalman
    from tests.test_dynamics import synthetic

    data = synthetic(obs_dim=3, act_dim=2)
    model = DynamicsModel(n_models=1, obs_dim=3, act_dim=2, hidden=[4], seeds=[0])
    with pytest.raises(RailError, match="3 dims, Hopper-v5's have 11"):
        fit_kalman(data, np.ones(len(data), bool), model, min_rate=0.01)


@pytest.mark.agents
def test_kalman_cells_through_the_grid(agents_dir: Path, tmp_path: Path) -> None:
    from rail.grid.executor import LocalExecutor
    from rail.grid.run import plan, run_grid
    from rail.grid.spec import PaperConfig, paper_cells
    from rail.grid.store import ResultStore
    from rail.methods.online import start_method
    from tests.test_dynamics import tiny_dynamics
    from tests.test_grid import tiny_paper, tiny_params

    tiny = dataclasses.asdict(tiny_dynamics(data="all", lipschitz="none"))
    own = {"bc-kalman": {"dynamics": tiny}, "ccil-kalman": {"ccil": {"dynamics": {"Hopper-v5": tiny}}}}
    own["ccil-kalman"]["kalman"] = {"dynamics": tiny}
    own["ccil-kalman-posterior-pair"] = {"ccil_kalman": own["ccil-kalman"]}
    params = dataclasses.replace(tiny_params(agents_dir), methods=own)
    paper = dataclasses.replace(
        tiny_paper(tmp_path / "results"),
        seeds=[0, 1],
        methods=["bc-expert", "bc-kalman", "ccil-kalman", "ccil-kalman-posterior-pair"],
        coverage=dataclasses.replace(PaperConfig().coverage, sets={}),
        discriminator_sizes=dataclasses.replace(PaperConfig().discriminator_sizes, expert_episodes=[]),
        online=dataclasses.replace(
            PaperConfig().online,
            methods=[
                "ccil-kalman-frozen",
                "ccil-kalman-online",
                "ccil-kalman-posterior-pair-frozen",
                "ccil-kalman-select",
            ],
            sigmas=[0.2],
            noise_spaces=["raw"],
        ),
    )
    store = ResultStore(Path(paper.results))
    tasks = plan(paper, params, store).tasks
    models = [t for t in tasks if t.name == "dynamics"]
    assert len(models) == 2  # CCIL's and the filter's (shared by every Kalman method), of the same settings
    assert {t.cell.settings.get("anneal", False) for t in models} == {False, True}
    run_grid(paper, params, LocalExecutor(), log=lambda line: None)
    cells = {c.method: c for c in paper_cells(paper, params) if c.kind == "offline"}
    stored = {m: store.load(cell) for m, cell in cells.items()}
    plain, filtered = (stored[m]["evaluation"]["raw"] for m in ("bc-expert", "bc-kalman"))
    assert stored["bc-kalman"]["final_nll"] == stored["bc-expert"]["final_nll"]  # the same policy
    assert plain["sigma=0.2"]["returns"] != filtered["sigma=0.2"]["returns"]  # acting on other inputs
    assert len(stored["bc-kalman"]["extra"]["kalman"]["model_error"]) == 2
    ccil_kalman = stored["ccil-kalman"][
        "extra"
    ]  # CCIL's labels from the grid's shared dynamics cell, its filter
    assert len(ccil_kalman["labels"]["kept"]) == 2 and len(ccil_kalman["kalman"]["model_error"]) == 2
    assert ccil_kalman["kalman"] == stored["bc-kalman"]["extra"]["kalman"]  # one process model
    pair = stored["ccil-kalman-posterior-pair"]
    assert pair["final_nll"] == stored["ccil-kalman"]["final_nll"]  # the same policy, acting on drawn pairs
    assert pair["evaluation"]["raw"]["sigma=0.2"] != stored["ccil-kalman"]["evaluation"]["raw"]["sigma=0.2"]
    deployed = {m: stored[m]["deployed"] for m in stored}  # per seed: the policy's weights and its filter
    assert deployed["bc-kalman"] != deployed["bc-expert"]  # the same policy, on a filter
    assert (
        deployed["ccil-kalman-posterior-pair"] != deployed["ccil-kalman"]
    )  # the same filter, on drawn pairs
    # online: each run deploys its START's offline cell; only ccil-kalman-online updates (once per episode)
    starts = {t.cell.method: t.deps[2] for t in tasks if t.name == "online"}
    assert starts == {
        "ccil-kalman-frozen": cells["ccil-kalman"].key,
        "ccil-kalman-online": cells["ccil-kalman"].key,
        "ccil-kalman-posterior-pair-frozen": cells["ccil-kalman-posterior-pair"].key,
        "ccil-kalman-select": cells["ccil-kalman-posterior-pair"].key,
    }
    runs = {c.method: store.load(c)["runs"] for c in paper_cells(paper, params) if c.kind == "online"}
    for seed in ("0", "1"):
        frozen, online = (runs[m][seed]["episodes"] for m in ("ccil-kalman-frozen", "ccil-kalman-online"))
        assert [e["updates"] for e in frozen] == [0, 0] and [e["updates"] for e in online] == [1, 1]
        assert frozen[0]["return"] == online[0]["return"]  # the same policy and filter until the first update
        on_pairs = runs["ccil-kalman-posterior-pair-frozen"][seed]["episodes"]
        assert [e["updates"] for e in on_pairs] == [0, 0] and on_pairs[0]["return"] != frozen[0]["return"]
        # the rule choice explores: its first episode acts on the estimate, its second on drawn pairs
        chosen = runs["ccil-kalman-select"][seed]["episodes"]
        assert [e["return"] for e in chosen] == [frozen[0]["return"], on_pairs[1]["return"]]
    started = {(m, int(s)): run["deployed"] for m, by_seed in runs.items() for s, run in by_seed.items()}
    assert started == {(m, s): deployed[start_method(m)][s] for m, s in started}  # what its START evaluated


# ---- ccil-kalman-replay: the policy trained on the filter's estimates along noisy replays of D_E ----------


class _Recorder(_Echo):
    """Hands the noisy observation on and records the actions it is told were taken."""

    def __init__(self) -> None:
        self.actions: list[np.ndarray] = []

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        self.actions.append(np.where(alive[..., None], action, np.nan))
        return obs.copy()


def two_replayed_episodes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of two episodes of 3 and 5 steps: obs (8, 2), action (8, 1) = the row's index, episode ids."""
    obs = np.arange(16, dtype=np.float64).reshape(8, 2)
    return obs, np.arange(8, dtype=np.float64)[:, None], np.array([4, 4, 4, 7, 7, 7, 7, 7])


def test_replayed_estimates_follow_the_rows_and_their_actions() -> None:
    from rail.methods.offline.ccil_kalman_replay import ReplaySettings, replayed_estimates

    obs, action, episode = two_replayed_episodes()
    recorder = _Recorder()
    spec = type("Spec", (), {"start": lambda self: recorder})()
    settings = ReplaySettings(draws=3, sigma_max=0.0)
    estimates = replayed_estimates(spec, obs, action, episode, settings, obs_std=np.ones(2), seeds=[0, 1])
    assert estimates.shape == (2, 3 * 8, 2)
    np.testing.assert_array_equal(estimates, np.broadcast_to(np.tile(obs, (3, 1)), estimates.shape))
    # at step t every live replay is told the action of its episode's step t - 1
    told = np.stack(recorder.actions)[:, 0, :, 0]  # (steps - 1, replays): episode 4 then 7, three times
    np.testing.assert_array_equal(told[:, 0], [0, 1, np.nan, np.nan])
    np.testing.assert_array_equal(told[:, 1], [3, 4, 5, 6])
    np.testing.assert_array_equal(told[:, 2:], np.tile(told[:, :2], (1, 2)))


def test_replays_take_turns_at_the_noise_shapes_and_each_seed_has_its_own_stream() -> None:
    from rail.methods.offline.ccil_kalman_replay import ReplaySettings, replayed_estimates

    obs, action, episode = np.zeros((2000, 2)), np.zeros((2000, 1)), np.repeat([0, 1], 1000)
    obs_std = np.array([1.0, 10.0])
    settings = ReplaySettings(draws=40, sigma_max=0.2)
    both = replayed_estimates(_Echo(), obs, action, episode, settings, obs_std=obs_std, seeds=[0, 1])
    alone = replayed_estimates(_Echo(), obs, action, episode, settings, obs_std=obs_std, seeds=[1])
    np.testing.assert_array_equal(both[1], alone[0])
    assert not np.allclose(both[0], both[1])
    # per seed, draw, episode and dim: σ (raw) or σ · obs_std (std)
    spread = both.reshape(2, 40, 2, 1000, 2).std(3)
    ratio = spread[..., 1] / spread[..., 0]
    np.testing.assert_allclose(ratio[:, 0::2], 1.0, rtol=0.15)  # replays 0, 2, ... of each episode: raw
    np.testing.assert_allclose(ratio[:, 1::2], 10.0, rtol=0.15)  # replays 1, 3, ...: std
    sigma = spread[..., 0]  # σ ~ U(0, 0.2) per replay (each episode its own): mean 0.1, sd 0.058
    assert sigma.max() < 0.21 and 0.08 < sigma.mean() < 0.12 and sigma.std() > 0.04


def test_replayed_estimates_of_the_spring_are_sharper_than_its_observations() -> None:
    """The training target: with the system's own model the estimates err far less than one observation."""
    from rail.methods.offline.ccil_kalman_replay import ReplaySettings, replayed_estimates

    x, states = np.array([0.05, 0.0]), []
    for _ in range(600):
        states.append(x)
        v_next = x[1] + (A @ x)[0]
        x = np.array([x[0] + DT / 2 * (x[1] + v_next), v_next])
    obs = np.array(states)
    spec = type("Spec", (), {"start": lambda self: KalmanEstimator(spring_structure(), spring)})()
    settings = ReplaySettings(draws=16, sigma_max=0.1, shapes=["raw"])
    estimates = replayed_estimates(
        spec, obs, np.zeros((600, 1)), np.zeros(600), settings, obs_std=np.ones(2), seeds=[0]
    )
    error = estimates[0].reshape(16, 600, 2)[:, 100:] - obs[100:]  # after the filter has settled
    assert np.sqrt((error[..., 0] ** 2).mean()) < 0.3 * 0.1 / 3**0.5  # the noise's rms is 0.1 / √3


def test_ccil_kalman_replay_has_ccil_kalmans_estimator_and_learns_from_the_replays() -> None:
    base, train, _ = fit_ccil_kalman("ccil-kalman")
    fitted, _, _ = fit_ccil_kalman("ccil-kalman-replay", replay={"draws": 4})
    np.testing.assert_array_equal(fitted.estimator.structure.q_learned, base.estimator.structure.q_learned)
    expert = int((train.train & train.data.is_expert).sum())
    assert fitted.extra["replay"]["rows"] == 4 * expert
    assert fitted.rows == base.rows + 4 * expert  # every seed learns from its own replays too
    assert fitted.extra["labels"] == base.extra["labels"]
    trained, plain = fitted.policy.state_dict(), base.policy.state_dict()
    assert any(not torch.equal(value, plain[name]) for name, value in trained.items())


def test_ccil_kalman_ensemble_trains_members_per_seed_on_ccils_rows_with_ccil_kalmans_estimator() -> None:
    base, _, _ = fit_ccil_kalman("ccil-kalman")
    fitted, _, _ = fit_ccil_kalman("ccil-kalman-ensemble", members=3)
    assert fitted.policy.net.n_models == 6 and fitted.policy.members == 3
    assert fitted.rows == base.rows and fitted.extra["labels"] == base.extra["labels"]
    np.testing.assert_array_equal(fitted.estimator.structure.q_learned, base.estimator.structure.q_learned)
    returns = evaluate_policy(
        fitted.policy, "Hopper-v5", sigma=0.1, space="raw", obs_std=np.ones(11), episodes=2, seed=0
    )
    assert returns.shape == (2, 2)  # one return per seed and episode, not per member


def test_ccil_kalman_ensemble_posterior_is_the_ensembles_policy_on_ccil_kalman_posteriors_rule() -> None:
    from rail.models.kalman import PosteriorPoints

    ensemble, _, _ = fit_ccil_kalman("ccil-kalman-ensemble", members=2)
    fitted, _, _ = fit_ccil_kalman("ccil-kalman-ensemble-posterior", members=2)
    for name, value in ensemble.policy.state_dict().items():
        torch.testing.assert_close(fitted.policy.state_dict()[name], value, rtol=0, atol=0)
    base, _, _ = fit_ccil_kalman("ccil-kalman")  # the filter is ccil-kalman's (16×), not the ensemble's (32×)
    np.testing.assert_array_equal(fitted.estimator.structure.q_learned, base.estimator.structure.q_learned)
    assert fitted.estimator.q_scale == base.estimator.q_scale == 16.0 and ensemble.estimator.q_scale == 32.0
    assert fitted.estimator.posterior_spread == 1.5 and fitted.estimator.posterior_pairs == 0
    assert isinstance(fitted.estimator.start(), PosteriorPoints)
    kw = dict(sigma=0.1, space="raw", obs_std=np.ones(11), episodes=2, seed=0)
    returns = evaluate_policy(fitted.policy, "Hopper-v5", estimator=fitted.estimator, **kw)
    assert returns.shape == (2, 2) and np.isfinite(returns).all()  # per seed, not per member


# ---- online: each seed's estimator, and ccil-kalman-online's process model learning from the run --------


def test_a_selected_estimator_gives_that_seeds_estimates() -> None:
    spec = KalmanSpec(spring_structure(2), tiny_dynamics([3, 4]), min_rate=0.05)
    structure = dataclasses.replace(
        spec.structure, learned=np.array([1, 3]), pos=np.array([0]), vel=np.array([1])
    )
    structure = dataclasses.replace(
        structure,
        q_learned=np.array([[0.1, 0.2], [0.3, 0.4]]),
        prior_mean=np.zeros(4),
        prior_var=np.ones(4),
    )
    spec = dataclasses.replace(spec, structure=structure)
    gen = np.random.default_rng(0)
    obs, actions = gen.normal(size=(6, 2, 1, 4)), gen.normal(size=(5, 2, 1, 2))
    both, one = spec.start(), spec.for_seed(1).start()
    np.testing.assert_allclose(one.reset(obs[0, 1:]), both.reset(obs[0])[1:], rtol=1e-6)
    for t in range(5):
        np.testing.assert_allclose(
            one.step(actions[t, 1:], obs[t + 1, 1:]), both.step(actions[t], obs[t + 1])[1:], rtol=1e-6
        )
    assert spec.for_seed(1).dynamics.kwargs["seeds"] == [4]
    # what an online cell records of the filter it deploys: its model's weights and its measured noise
    assert digest(spec.for_seed(1)) == digest(spec.for_seed(1)) != digest(spec.for_seed(0))


def test_an_online_run_refuses_drawn_actions_from_a_policy_on_posterior_points() -> None:
    from rail.config import OnlineConfig
    from rail.stages.online import Run, build_run

    spec = KalmanSpec(spring_structure(), tiny_dynamics([0]), posterior_spread=2.0)
    run = Run("Hopper-v5", "frozen", 0.1, 0, 0.5, 2)  # acts as online.act says: sampled
    with pytest.raises(
        RailError, match=r'frozen: .*posterior points.*scale 1.0\): give the method ACT = "mean"'
    ):
        build_run(OnlineConfig(act="sample"), run, None, None, None, None, None, None, estimator=spec)  # type: ignore[arg-type]


def _transition(s: np.ndarray, a: np.ndarray, s_next: np.ndarray, end: bool) -> Any:
    from rail.methods.online import Transition

    return Transition(s, a, a, 0.5, False, False, False, 0.0, s_next, end, False)


def test_the_online_learner_fits_the_filters_model_to_the_runs_next_estimates() -> None:
    from rail.methods.online.ccil_kalman_online import ProcessModelLearner, Settings

    model = tiny_dynamics([0])
    gen = np.random.default_rng(0)
    clean_s, clean_a = gen.normal(size=(200, 4)), gen.normal(size=(200, 2))
    settings = Settings(steps=300, lr=1e-2, online_share=1.0)  # only the run's rows
    learner = ProcessModelLearner(model, (clean_s, clean_a, clean_s), settings, seed=0)
    s, a = gen.normal(size=(50, 4)), gen.normal(size=(50, 2))
    shift = np.array([0.5, -0.5, 1.0, 0.0])  # the run's next estimates: s + shift
    asks = [learner.observe(_transition(s[t], a[t], s[t] + shift, end=t == 49)) for t in range(50)]
    assert asks == [False] * 49 + [True]  # an update at the episode's end

    def error() -> float:
        with torch.no_grad():
            got = model.residual(
                torch.tensor(s[None], dtype=torch.float32), torch.tensor(a[None], dtype=torch.float32)
            )
        return float(np.abs(got[0].numpy() - shift).mean())

    before = error()
    record = learner.update()
    assert record["samples"] == 50 and record["gradient_steps"] == 300
    assert record["model_loss_after"] < record["model_loss_before"]
    assert error() < 0.2 * before  # the model now predicts the run's transitions


def _episode(learner: Any, shifted: list[bool]) -> bool:
    """Feed one episode of steps flagged `shifted` to the learner; whether it asked for an update at the end."""
    from rail.methods.online import Transition

    s, a = np.zeros(4), np.zeros(2)
    asks = [
        learner.observe(Transition(s, a, a, 0.0, flag, flag, False, 0.0, s, t == len(shifted) - 1, False))
        for t, flag in enumerate(shifted)
    ]
    assert asks == [False] * (len(shifted) - 1) + [True]
    return learner.update()["gradient_steps"] == 0


def test_the_rule_choice_plays_both_rules_then_the_one_kappa_flags_less() -> None:
    from rail.methods.online.ccil_kalman_select import RuleChoice, Settings, learner

    pair = KalmanSpec(spring_structure(), tiny_dynamics([0]), posterior_spread=1.0, posterior_pairs=1)
    choice = RuleChoice(pair, Settings(explore=2).explore)
    played = []
    # the estimate's episodes are flagged 1/4 and 3/4 (mean 1/2), the pair's 1/4 and 1/4: the pair wins
    for flags in ([1, 0, 0, 0], [1, 0, 0, 0], [1, 1, 1, 0], [0, 1, 0, 0], [1, 1, 1, 0], [1, 1, 1, 1]):
        played.append(choice.rule)
        filtering = choice.start()
        assert isinstance(filtering, KalmanEstimator if choice.rule == 0 else PosteriorPairs)
        assert _episode(choice, [bool(f) for f in flags])  # nothing is trained
    # explore (0, 1, 0, 1), then the pair, until its flagged episodes lift its mean (9/16) above the estimate's
    assert played == [0, 1, 0, 1, 1, 1]
    assert choice.rule == 0
    with pytest.raises(RailError, match=r"drawn posterior pairs.*a filter without pairs"):
        learner(type("Ctx", (), {"estimator": dataclasses.replace(pair, posterior_pairs=0)})())  # type: ignore[arg-type]


def test_each_online_method_is_compared_with_the_frozen_run_of_its_own_policy() -> None:
    from rail.methods.online import frozen_baseline

    names = ["rail", "frozen-mean", "frozen", "gail", "ccil-kalman-frozen", "ccil-kalman-online"]
    assert [frozen_baseline(m, names) for m in names] == [
        "frozen",  # the frozen run that samples its actions, as rail does
        "frozen",  # μ(s) against the same policy's sampled actions
        None,  # the sampled-action baseline itself
        "frozen",
        None,
        "ccil-kalman-frozen",
    ]
    assert frozen_baseline("ccil-kalman-online", ["rail", "frozen"]) is None  # no frozen ccil-kalman listed


def test_a_policy_that_does_not_learn_online_acts_with_its_mean_and_its_cells_say_so() -> None:
    from rail.config import Params
    from rail.grid.spec import data_spec, online_cell
    from rail.methods.online import act_of

    methods = ("rail", "frozen", "frozen-mean", "ccil-kalman-frozen", "ccil-kalman-online")
    assert [act_of(m, "sample") for m in methods] == ["sample", "sample", "mean", "mean", "mean"]
    params = Params()
    data = data_spec(params, "Hopper-v5")
    cells = {m: online_cell(params, data, m, 0.1, "raw", (0,)) for m in ("frozen", "ccil-kalman-frozen")}
    assert cells["frozen"].settings["online"]["act"] == "sample"
    assert cells["ccil-kalman-frozen"].settings["online"]["act"] == "mean"
    assert cells["ccil-kalman-frozen"].settings["offline"]["start"]["method"] == "ccil-kalman"
    assert "start" not in cells["frozen"].settings["offline"]  # RAIL's cells keep their keys
