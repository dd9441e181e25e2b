"""The learned dynamics model and the two methods built on it: CCIL's corrective labels and ε filter, Stable
BC's eigenvalue penalty, their bad input, and a tiny run of each through the grid."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import polars as pl
import pytest
import torch

from rail.data.dataset import Transitions, dataset_paths, describe, read_dataset, write_dataset
from rail.data.offline import OfflineData
from rail.errors import RailError
from rail.methods.offline import TrainingSet, ccil, method_settings, stable_bc
from rail.methods.offline.ccil import LabelSettings, corrective_labels, training_rows
from rail.methods.offline.stable_bc import closed_loop_jacobian, eigen_penalty
from rail.models.dynamics import DynamicsModel, DynamicsSettings, check_transitions, fit_dynamics
from rail.models.mlp import StackedMLP
from tests.conftest import small_policy

LAM = 1e-4


# ---- hand-made data ------------------------------------------------------------------------------------


def offline(
    obs: np.ndarray,
    action: np.ndarray,
    next_obs: np.ndarray,
    episode: list[int],
    terminated: list[bool],
    truncated: list[bool],
    tier: list[int] | None = None,
    env_id: str = "Hopper-v5",
) -> OfflineData:
    n = len(obs)
    return OfflineData(
        obs=np.asarray(obs, np.float32),
        action=np.asarray(action, np.float32),
        tier=np.asarray(tier if tier is not None else [0] * n, np.int8),
        episode=np.asarray(episode, np.int64),
        tiers=["expert", "random"],
        fingerprint="hand-made",
        next_obs=np.asarray(next_obs, np.float32),
        terminated=np.asarray(terminated, bool),
        truncated=np.asarray(truncated, bool),
        env_id=env_id,
        folder="hand-made",
    )


def two_episodes(**changes: object) -> OfflineData:
    """Episode 0: rows 0-1 (cut after row 1), episode 1: rows 2-3 (terminated); s = (x, 0), a 1-D action."""
    columns = dict(
        obs=[[0, 0], [1, 0], [10, 0], [11, 0]],
        action=[[0.5], [2.0], [-1.0], [3.0]],
        next_obs=[[1, 0], [2, 0], [11, 0], [12, 0]],
        episode=[0, 0, 1, 1],
        terminated=[False, False, False, True],
        truncated=[False, True, False, False],
    )
    return offline(**{**columns, **changes})  # type: ignore[arg-type]


def linear_dynamics(n_models: int, obs_dim: int, act_dim: int) -> DynamicsModel:
    """A stack of linear f(s, a) = [s, a] @ W + b (no hidden layer), identity normalisation; all zero."""
    model = DynamicsModel(
        n_models=n_models, obs_dim=obs_dim, act_dim=act_dim, hidden=[], seeds=list(range(n_models))
    )
    with torch.no_grad():
        model.net.weights[0].zero_()
        model.net.biases[0].zero_()
    return model


def hand_model() -> DynamicsModel:
    """Model 0: f(s, a) = (a + 1, 0); model 1: f ≡ 0."""
    model = linear_dynamics(2, 2, 1)
    with torch.no_grad():
        model.net.weights[0][0, 2, 0] = 1.0  # input 2 is the action
        model.net.biases[0][0, 0, 0] = 1.0
    return model


def training_set(data: OfflineData, holdout: np.ndarray | None = None) -> TrainingSet:
    density = SimpleNamespace(
        holdout=np.zeros(len(data), bool) if holdout is None else holdout,
        obs_mean=data.obs.mean(0),
        obs_std=data.obs.std(0) + 1e-3,
    )
    return TrainingSet(data, density)  # type: ignore[arg-type]


def synthetic(
    episodes: int = 6, steps: int = 40, obs_dim: int = 3, act_dim: int = 2, seed: int = 0
) -> OfflineData:
    """s' = s + 0.1 (A s + B a) with a = K s + noise; the first half of the episodes is the expert tier."""
    rng = np.random.default_rng(seed)
    a_mat, b_mat = rng.normal(size=(obs_dim, obs_dim)) * 0.3, rng.normal(size=(obs_dim, act_dim))
    k_mat = rng.normal(size=(act_dim, obs_dim)) * 0.3
    obs, action, next_obs, episode, ends = [], [], [], [], []
    for e in range(episodes):
        s = rng.normal(size=obs_dim)
        for t in range(steps):
            a = k_mat @ s + 0.1 * rng.normal(size=act_dim)
            s_next = s + 0.1 * (a_mat @ s + b_mat @ a)
            obs.append(s), action.append(a), next_obs.append(s_next), episode.append(e)
            ends.append(t == steps - 1)
            s = s_next
    tier = [0 if e < episodes // 2 else 1 for e in episode]
    return offline(obs, action, next_obs, episode, [False] * len(obs), ends, tier)


def tiny_dynamics(**changes: object) -> DynamicsSettings:
    return dataclasses.replace(DynamicsSettings(hidden=[16], epochs=3, batch_size=32, log_every=1), **changes)


# ---- CCIL's labels and ε filter ------------------------------------------------------------------------


def test_backward_euler_labels_and_the_epsilon_filter() -> None:
    data = two_episodes()
    rows = np.arange(4)
    check_transitions(data, rows, "test")  # consistent: both episodes end on a flag
    labels = corrective_labels(
        hand_model(), data.obs, data.action, data.next_obs, LabelSettings(epsilon=3.0), seeds=[0, 1]
    )
    # model 0: s* = s_t − f(s_t, a_t) = (x − a − 1, 0); distance ‖s* − s_t‖ = |a + 1|
    #   row 0: (0 − 1.5, 0) = (−1.5, 0), 1.5 < 3 kept; row 1: (1 − 3, 0) = (−2, 0), 3 is not < 3: dropped
    #   row 2: (10 − 0, 0) = (10, 0), 0 kept;           row 3: (11 − 4, 0) = (7, 0), 4: dropped
    np.testing.assert_allclose(labels.obs[0], [[-1.5, 0], [-2, 0], [10, 0], [7, 0]])
    np.testing.assert_allclose(labels.distance[0], [1.5, 3.0, 0.0, 4.0])
    assert labels.keep[0].tolist() == [True, False, True, False]
    # model 1 (f ≡ 0): s* = s_t, distance 0, all kept; every label keeps the expert's action
    np.testing.assert_allclose(labels.obs[1], data.obs)
    assert labels.keep[1].all()
    np.testing.assert_allclose(labels.action, np.stack([data.action] * 2))
    no_filter = corrective_labels(
        hand_model(), data.obs, data.action, data.next_obs, LabelSettings(epsilon=None), seeds=[0, 1]
    )
    assert no_filter.keep.all()  # Walker2d's config: no epsilon, no filter
    fast = LabelSettings(kind="backward_euler_fast", epsilon=3.0)
    same = corrective_labels(hand_model(), data.obs, data.action, data.next_obs, fast, seeds=[0, 1])
    np.testing.assert_array_equal(same.obs, labels.obs)  # the closed form of backward_euler's Newton solve


def test_noisy_action_labels_start_from_the_rows_own_next_observation() -> None:
    data = two_episodes()
    settings = LabelSettings(kind="noisy_action", epsilon=3.0, num_labels=2, delta=0.0)
    labels = corrective_labels(hand_model(), data.obs, data.action, data.next_obs, settings, seeds=[0, 1])
    assert labels.source.tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    # model 0: s* = s_{t+1} − f(s_{t+1}, a_t) = (x' − a − 1, 0), distance to s_t
    #   row 0: (1 − 1.5) = −0.5, 0.5 kept; row 1: (2 − 3) = −1, |−1 − 1| = 2 kept
    #   row 2: (11 − 0) = 11, 1 kept;       row 3: (12 − 4) = 8, |8 − 11| = 3 dropped
    # Row 1 ends episode 0: its s_{t+1} is its own next_obs (2, 0), not row 2's obs (10, 0), which would make
    # the crossing label (10 − 3, 0) = (7, 0).
    np.testing.assert_allclose(labels.obs[0, ::2, 0], [-0.5, -1.0, 11.0, 8.0])
    assert not np.isclose(labels.obs[:, :, 0], 7.0).any()
    assert labels.keep[0].tolist() == [True, True, True, True, True, True, False, False]
    np.testing.assert_allclose(labels.distance[1], [1.0] * 8)  # model 1: s* = s_{t+1}, ‖s_{t+1} − s_t‖ = 1
    noisy = corrective_labels(
        hand_model(),
        data.obs,
        data.action,
        data.next_obs,
        dataclasses.replace(settings, delta=0.1),
        seeds=[0, 1],
    )
    assert not np.allclose(noisy.action[0], noisy.action[1])  # each seed its own action noise
    assert np.abs(noisy.action - data.action[labels.source]).max() < 1.0


def test_bc_rows_are_the_expert_data_and_each_seeds_kept_labels() -> None:
    data = two_episodes()
    labels = corrective_labels(
        hand_model(), data.obs, data.action, data.next_obs, LabelSettings(epsilon=3.0), seeds=[0, 1]
    )
    obs, action, weights = training_rows(data.obs, data.action, labels, expert_weight=21.0)
    assert obs.shape == (4 + 2 * 4, 2) and action.shape == (12, 1)
    # D_E at 21 (HalfCheetah's balance: 1 + 20 labels), then model 0's labels, then model 1's
    assert weights[0].tolist() == [21] * 4 + [1, 0, 1, 0] + [0] * 4
    assert weights[1].tolist() == [21] * 4 + [0] * 4 + [1] * 4
    np.testing.assert_allclose(obs[4:8], labels.obs[0])


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"truncated": [False, False, False, False]},
            "row 1 .* ends its episode without a terminated/truncated",
        ),
        ({"truncated": [True, True, False, False]}, "row 0 .* has an end flag, yet its episode goes on"),
        (
            {"next_obs": [[5, 0], [2, 0], [11, 0], [12, 0]]},
            "row 0 .* next_obs that is not the next row's obs",
        ),
        (  # two episodes joined into one: row 1's next_obs is not row 2's obs
            {"episode": [0, 0, 0, 0], "truncated": [False] * 4},
            "row 1 .* next_obs that is not the next row's obs",
        ),
    ],
)
def test_a_transition_that_would_cross_an_episode_boundary_is_refused(changes: dict, message: str) -> None:
    data = two_episodes(**changes)
    with pytest.raises(
        RailError, match=rf"ccil: hand-made tier expert, {message}.*cross an episode boundary"
    ):
        check_transitions(data, np.arange(4), "ccil")
    with pytest.raises(RailError, match="cross an episode boundary"):
        fit_dynamics(training_set(data), tiny_dynamics(), seeds=[0], desc="ccil")


def test_a_dataset_without_next_observations_is_refused_naming_the_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 5
    data = Transitions(
        episode=np.zeros(n, np.int32),
        step=np.arange(n, dtype=np.int32),
        obs=rng.normal(size=(n, 2)).astype(np.float32),
        action=rng.normal(size=(n, 1)).astype(np.float32),
        reward=np.zeros(n, np.float32),
        terminated=np.zeros(n, bool),
        truncated=np.arange(n) == n - 1,
        next_obs=rng.normal(size=(n, 2)).astype(np.float32),
    )
    info = describe(
        data, env_id="Hopper-v5", tier="expert", obs_names=["p", "q"], action_names=["u"], source={}, seed=0
    )
    write_dataset(tmp_path, data, info)
    parquet, _ = dataset_paths(tmp_path, "expert")
    for column in ("next_obs", "terminated"):
        write_dataset(tmp_path, data, info)
        pl.read_parquet(parquet).drop(column).write_parquet(parquet)
        with pytest.raises(RailError, match=rf"expert.parquet: no column '{column}'"):
            read_dataset(tmp_path, "expert")


# ---- the dynamics model --------------------------------------------------------------------------------


def test_the_jacobians_equal_autograds() -> None:
    torch.manual_seed(0)
    net = StackedMLP(2, [5, 7, 6, 3], [0, 1])
    x = torch.randn(2, 4, 5)
    reference = torch.func.jacrev(lambda z: net(z).sum((0, 1)))(x).permute(1, 2, 0, 3)
    torch.testing.assert_close(net.jacobian(x), reference)
    torch.testing.assert_close(net.jacobian(x, slice(0, 2)), reference[:, :, :2])
    stats = {
        "s_shift": [0.1, -0.2, 0.3],
        "s_scale": [2.0, 0.5, 1.0],
        "a_shift": [0.0, 1.0],
        "a_scale": [3.0, 1.0],
    }
    stats |= {"out_shift": [0.01, 0.0, -0.02], "out_scale": [0.1, 1e-9, 0.3]}  # dim 1: constant, masked
    model = DynamicsModel(n_models=2, obs_dim=3, act_dim=2, hidden=[8], seeds=[0, 1], **stats)
    s, a = torch.randn(2, 4, 3), torch.randn(2, 4, 2)
    j_s, j_a = model.jacobian(s, a)
    full = torch.func.jacrev(lambda x: model.residual(x[..., :3], x[..., 3:]).sum((0, 1)))(
        torch.cat([s, a], -1)
    )
    full = full.permute(1, 2, 0, 3)
    torch.testing.assert_close(torch.cat([j_s, j_a], -1), full)
    assert (model.residual(s, a)[..., 1] == 0).all()  # CCIL's mask: a constant dim has no residual


def test_fit_dynamics_learns_each_seed_alone_and_every_lipschitz_control_runs() -> None:
    data = synthetic()
    train = training_set(data, holdout=data.episode == 0)  # episode 0 (expert) held out
    settings = tiny_dynamics(lipschitz="none", epochs=60, hidden=[32])
    model = fit_dynamics(train, settings, seeds=[1, 3], desc="test")
    assert model.report["rows"] == 2 * 40  # expert episodes 1 and 2: CCIL's dynamics see D_E only
    still = np.linalg.norm(data.next_obs - data.obs, axis=1)[data.episode == 0].mean()
    assert max(model.report["heldout_error"]) < 0.5 * still  # better than predicting s' = s
    alone = fit_dynamics(train, settings, seeds=[3], desc="test")  # seed 3's model does not see seed 1's
    for w_pair, w_alone in zip(model.net.weights, alone.net.weights, strict=True):
        torch.testing.assert_close(w_pair[1:], w_alone, atol=1e-5, rtol=1e-4)
    annealed = fit_dynamics(train, settings, seeds=[1, 3], desc="test", anneal=True)  # the Kalman model's lr
    annealed_alone = fit_dynamics(train, settings, seeds=[3], desc="test", anneal=True)
    torch.testing.assert_close(
        annealed.net.weights[0][1:], annealed_alone.net.weights[0], atol=1e-5, rtol=1e-4
    )
    assert not torch.allclose(annealed.net.weights[0], model.net.weights[0], atol=1e-3)  # another schedule
    everything = fit_dynamics(
        train, dataclasses.replace(settings, data="all", epochs=1), seeds=[0], desc="test"
    )
    assert everything.report["rows"] == 5 * 40  # the [decision]: D_O when data = all
    for kind in ("soft_sampling", "slack", "spectral_normalization"):
        fitted = fit_dynamics(
            train, tiny_dynamics(lipschitz=kind, lipschitz_constraint=0.5), seeds=[0, 1], desc="t"
        )
        assert np.isfinite(fitted.report["train_error"]).all(), kind
    for w in fitted.net.weights:  # spectral normalisation: every layer's σ at most L (one power step a step)
        assert torch.linalg.matrix_norm(w.detach(), ord=2).max() < 0.5 * 1.1


def test_a_dynamics_model_of_other_dims_is_refused() -> None:
    model = linear_dynamics(2, 3, 1)  # seeds [0, 1]
    model.check_dims(3, 1, [0, 1], "stable-bc")
    with pytest.raises(
        RailError, match=r"stable-bc: the dynamics model has obs_dim, act_dim, seeds = \(3, 1, \[0, 1\]\)"
    ):
        model.check_dims(11, 3, [0, 1], "stable-bc")
    with pytest.raises(RailError, match="seeds"):
        model.check_dims(3, 1, [0, 2], "stable-bc")  # model 1 would serve seed 2's policy


# ---- Stable BC's penalty -------------------------------------------------------------------------------


def test_the_eigenvalue_penalty_counts_the_positive_real_parts() -> None:
    # continuous time (the reference's ẋ = F(x, π(x))): stable iff every Re λ < 0, so only Re λ > 0 is paid
    cases = {
        "diag(0.5, -1)": ([[0.5, 0.0], [0.0, -1.0]], 0.5),
        "0.5, -1 not diagonal": ([[0.5, -1.5], [0.0, -1.0]], 0.5),  # triangular: the same eigenvalues
        "0.3 ± i": ([[0.3, -1.0], [1.0, 0.3]], 0.6),  # both halves of a complex pair count
        "stable": ([[-1.0, 2.0], [0.0, -0.5]], 0.0),
    }
    a = torch.tensor([m for m, _ in cases.values()])
    torch.testing.assert_close(eigen_penalty(a, LAM, "t"), torch.tensor([LAM * p for _, p in cases.values()]))


def test_the_closed_loop_jacobian_goes_through_the_policy() -> None:
    # f(s, a) = A0 s + B a, μ(s) = K s: A = A0 + B K. A0 = [[0, 1], [0, 0]] (eigenvalues 0, 0) and
    # B = (0, 1)ᵀ; K = (1, 0) gives A = [[0, 1], [1, 0]] with eigenvalues ±1: penalty λ · 1
    dynamics = linear_dynamics(1, 2, 1)
    policy = small_policy(2, 1, 4, [0])
    policy.net = StackedMLP(1, [2, 2], [0])  # linear: outputs (mean, log σ)
    with torch.no_grad():
        dynamics.net.weights[0][0] = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # [s0, s1, a] @ W
        policy.net.weights[0].zero_()
        policy.net.biases[0].zero_()
        policy.net.weights[0][0, 0, 0] = 1.0  # μ = s0
    s = torch.tensor([[[0.3, -2.0], [1.0, 4.0]]])
    a = closed_loop_jacobian(dynamics, policy, s)
    torch.testing.assert_close(a, torch.tensor([[[0.0, 1.0], [1.0, 0.0]]]).expand(1, 2, 2, 2))
    torch.testing.assert_close(eigen_penalty(a, LAM, "t"), torch.full((1, 2), LAM))
    # per second: A / dt with dt = 0.5 has eigenvalues ±2
    torch.testing.assert_close(eigen_penalty(a / 0.5, LAM, "t"), torch.full((1, 2), 2 * LAM))


def test_the_closed_loop_jacobian_and_its_gradient_equal_autograds_on_relu_nets() -> None:
    torch.manual_seed(1)
    stats = {"s_shift": np.zeros(3), "s_scale": np.full(3, 0.5), "out_scale": np.full(3, 0.2)}
    dynamics = DynamicsModel(n_models=2, obs_dim=3, act_dim=2, hidden=[16, 16], seeds=[0, 1], **stats)
    dynamics.requires_grad_(False)
    policy = small_policy(3, 2, 16, [0, 1], obs_mean=np.full(3, 0.1), obs_std=np.full(3, 2.0))
    s = torch.randn(2, 5, 3)

    def loop(x: torch.Tensor) -> torch.Tensor:
        return dynamics.residual(x, policy(x)[0]).sum((0, 1))

    reference = torch.func.jacrev(loop)(s).permute(1, 2, 0, 3)
    ours = closed_loop_jacobian(dynamics, policy, s)
    torch.testing.assert_close(ours, reference)
    grads = [torch.autograd.grad(j.square().sum(), policy.net.weights[0])[0] for j in (ours, reference)]
    torch.testing.assert_close(grads[0], grads[1])  # ∂²f̂/∂s∂a = 0 between a ReLU net's kinks


def test_a_non_finite_jacobian_or_eigenvalue_is_refused() -> None:
    with pytest.raises(RailError, match="stable-bc step 7: the closed-loop Jacobian has NaN/inf"):
        eigen_penalty(torch.tensor([[[math.nan, 0.0], [0.0, 1.0]]]), LAM, "stable-bc step 7")
    with pytest.raises(RailError, match="closed-loop Jacobian has NaN/inf"):
        eigen_penalty(torch.tensor([[[math.inf, 0.0], [0.0, 1.0]]]), LAM, "x")
    model, data = hand_model(), two_episodes()
    with torch.no_grad():
        model.net.biases[0][1, 0, 1] = math.nan
    with pytest.raises(RailError, match="ccil seeds 0-1: the dynamics model gave NaN/inf residuals"):
        corrective_labels(
            model, data.obs, data.action, data.next_obs, LabelSettings(), [0, 1], "ccil seeds 0-1"
        )


# ---- the methods ---------------------------------------------------------------------------------------


def tiny_options(method: str) -> object:
    dynamics = {"Hopper-v5": dataclasses.asdict(tiny_dynamics())}
    own = {"ccil": {"dynamics": dynamics}, "stable-bc": {"dynamics": dynamics}}[method]
    return method_settings(method, {method: own})


def test_ccil_and_stable_bc_fit_a_stack_of_policies() -> None:
    from rail.config import PolicyConfig

    data = synthetic()
    train = training_set(data, holdout=data.episode == 0)
    cfg = PolicyConfig(steps=6, batch_size=16, log_every=3, hidden=[16])
    fitted = ccil.fit(train, cfg, seeds=[0, 1], weighting="sample", options=tiny_options("ccil"), desc="ccil")
    assert fitted.policy.net.n_models == 2 and np.isfinite(fitted.log[-1]["loss"])
    assert fitted.extra["labels"]["made"] == 80 and len(fitted.extra["labels"]["kept"]) == 2
    assert fitted.rows >= 80  # D_E's 80 training rows plus the kept labels
    fitted = stable_bc.fit(
        train, cfg, seeds=[0, 1], weighting="sample", options=tiny_options("stable-bc"), desc="stable-bc"
    )
    assert fitted.extra["dt"] == pytest.approx(0.008)  # Hopper: 4 frames of 2 ms
    assert [e["step"] for e in fitted.log] == [3, 6] and np.isfinite(fitted.log[-1]["penalty"])
    assert fitted.rows == 80


@pytest.mark.agents
def test_ccil_and_stable_bc_cells_through_the_grid(agents_dir: Path, tmp_path: Path) -> None:
    from rail.grid.executor import LocalExecutor
    from rail.grid.run import run_grid
    from rail.grid.spec import PaperConfig, paper_cells
    from rail.grid.store import ResultStore
    from tests.test_grid import tiny_paper, tiny_params

    dynamics = {env: dataclasses.asdict(tiny_dynamics(hidden=[32], epochs=2)) for env in ("Hopper-v5",)}
    params = dataclasses.replace(
        tiny_params(agents_dir), methods={"ccil": {"dynamics": dynamics}, "stable-bc": {"dynamics": dynamics}}
    )
    paper = dataclasses.replace(
        tiny_paper(tmp_path / "results"),
        seeds=[0, 1],
        methods=["bc-expert", "ccil", "stable-bc"],
        coverage=dataclasses.replace(PaperConfig().coverage, sets={}),
        discriminator_sizes=dataclasses.replace(PaperConfig().discriminator_sizes, expert_episodes=[]),
        online=dataclasses.replace(PaperConfig().online, methods=[]),
    )
    lines: list[str] = []
    run_grid(paper, params, LocalExecutor(), log=lines.append)
    # one dynamics model for both methods (the same settings, data and seeds), its report kept
    assert sum("] dynamics Hopper-v5" in line for line in lines) == 1
    store = ResultStore(Path(paper.results))
    assert len(list((store.root / "dynamics").rglob("*.json"))) == 1
    cells = {c.method: c for c in paper_cells(paper, params) if c.kind == "offline"}
    assert set(cells) == {"bc-expert", "ccil", "stable-bc"}
    for method, cell in cells.items():
        assert store.has(cell), method
        evaluation = store.load(cell)["evaluation"]
        scores = [x for space in evaluation.values() for sigma in space.values() for x in sigma["scores"]]
        assert len(scores) == 2 * 3 * 2 and np.isfinite(scores).all(), method  # 2 spaces × 3 σ × 2 seeds
    assert "method" in cells["ccil"].settings and "method" not in cells["bc-expert"].settings
    labels = store.load(cells["ccil"])["extra"]["labels"]  # what CCIL made of its labels is kept
    assert len(labels["kept"]) == 2 and labels["made"] >= max(labels["kept"])
