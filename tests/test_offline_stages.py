"""Offline stages on a tiny synthetic D_O: stale or missing upstream outputs and NaN losses stop cleanly."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from rail.config import DensityConfig, DiscriminatorConfig, EvaluateConfig, Params, PolicyConfig
from rail.data.dataset import Transitions, describe, write_dataset
from rail.data.rollout import rollout, uniform_policy
from rail.errors import RailError
from rail.methods.bc import BCSettings, train_bc
from rail.models.numpy_nets import NumpyPolicy
from rail.paths import policy_dir
from rail.stages.density import run_density
from rail.stages.discriminator import run_discriminator
from rail.stages.evaluate import run_evaluate
from rail.stages.policy import run_policy
from rail.stages.report import run_report
from tests.conftest import small_policy


def write_tier(folder: Path, tier: str, seed: int, episodes: int) -> None:
    rng = np.random.default_rng(seed)
    data = Transitions.from_episodes(
        rollout(
            "Hopper-v5",
            uniform_policy(-np.ones(3), np.ones(3), rng),
            seed=seed,
            stream=tier,
            n_episodes=episodes,
            n_envs=4,
        )
    )
    info = describe(
        data,
        env_id="Hopper-v5",
        tier=tier,
        obs_names=[f"o{i}" for i in range(11)],
        action_names=["a", "b", "c"],
        source={"kind": "test"},
        seed=seed,
    )
    write_dataset(folder, data, info)


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A working directory with tiny demos for Hopper-v5."""
    folder = tmp_path / "data" / "demos" / "Hopper-v5"
    write_tier(folder, "expert", 0, 10)
    write_tier(folder, "random", 1, 20)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    yield tmp_path
    os.chdir(cwd)


def tiny_params() -> Params:
    return Params(
        seeds=[0, 1],
        density=DensityConfig(helper_steps=20, components=[1]),
        discriminator=DiscriminatorConfig(steps=20, lambda_warm_steps=10, log_every=10),
        policy=PolicyConfig(steps=10),
    )


def test_stages_refuse_missing_and_stale_upstream_outputs(repo: Path) -> None:
    params = tiny_params()
    with pytest.raises(RailError, match=r"density\.npz: not found; run the density stage first"):
        run_discriminator(params, "Hopper-v5", "rail")
    assert "density Hopper-v5" in run_density(params, "Hopper-v5")
    with pytest.raises(RailError, match=r"weights\.npz: not found; run the discriminator stage first"):
        run_policy(params, "Hopper-v5", "rail")
    run_discriminator(params, "Hopper-v5", "rail")
    assert "policy Hopper-v5 rail" in run_policy(params, "Hopper-v5", "rail")
    with pytest.raises(RailError, match=r"params\.yaml field 'seeds' lists 3"):
        run_policy(Params(seeds=[0, 1, 2], policy=PolicyConfig(steps=10)), "Hopper-v5", "rail")
    write_tier(repo / "data" / "demos" / "Hopper-v5", "random", 2, 20)  # the demos changed under the models
    with pytest.raises(RailError, match="stale"):
        run_discriminator(params, "Hopper-v5", "rail")
    with pytest.raises(RailError, match="stale"):
        run_policy(params, "Hopper-v5", "bc-expert")


def test_a_history_policy_is_evaluated_on_its_windows_and_refused_without_them(repo: Path) -> None:
    params = replace(tiny_params(), evaluate=EvaluateConfig(sigmas=[0.1], noise_spaces=["raw"], episodes=1))
    run_density(params, "Hopper-v5")
    run_policy(params, "Hopper-v5", "bc-history")
    assert "evaluate Hopper-v5 bc-history" in run_evaluate(params, "Hopper-v5", "bc-history")
    (policy_dir("Hopper-v5", "bc-history") / "estimator.pt").unlink()  # the window's spec is gone
    with pytest.raises(RailError, match=r"model\.pt: field 'obs_dim' is 109, .* give 11"):
        run_evaluate(params, "Hopper-v5", "bc-history")


def test_missing_demos_point_to_the_demos_stage(tmp_path: Path) -> None:
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with pytest.raises(RailError, match="run the demos stage first"):
            run_density(tiny_params(), "Hopper-v5")
    finally:
        os.chdir(cwd)


def test_a_nan_loss_stops_training_instead_of_saving_a_nan_policy() -> None:
    policy = small_policy(2, 1, 8, [0])
    obs = np.ones((10, 2), np.float32)
    action = np.full((10, 1), np.nan, np.float32)
    with pytest.raises(RailError, match="BC loss became NaN/inf by step 5"):
        train_bc(
            policy,
            obs,
            action,
            weights=None,
            settings=BCSettings(steps=5, batch_size=4, lr=1e-3, weighting="sample", log_every=5),
            seed=0,
            desc="test",
        )


def test_evaluation_gives_every_seed_the_same_episodes() -> None:
    from rail.evaluation import evaluate_policy

    policy = small_policy(11, 3, 16, [5, 5, 6])
    kw = dict(space="std", obs_std=np.ones(11), episodes=2, seed=0)
    returns = evaluate_policy(policy, "Hopper-v5", sigma=0.1, **kw)
    assert returns.shape == (3, 2)
    np.testing.assert_array_equal(returns[0], returns[1])  # same model, same episodes and noise
    assert not np.array_equal(returns[0], returns[2])
    np.testing.assert_array_equal(returns, evaluate_policy(policy, "Hopper-v5", sigma=0.1, **kw))
    assert not np.array_equal(returns, evaluate_policy(policy, "Hopper-v5", sigma=0.0, **kw))


def test_a_demonstrator_plays_the_same_episodes_as_one_seed_with_its_steps_and_seeded_sampling() -> None:
    """A batch Policy of rail.data (what a zoo or SAC expert is) is evaluated like a one-seed stack: it sees
    each episode's step count, and its sampled actions (SB3 samples with torch) are seeded per call."""
    from rail.evaluation import evaluate_policy

    policy = small_policy(11, 3, 16, [5])
    kw = dict(space="raw", obs_std=np.ones(11), episodes=2, seed=0, sigma=0.05)
    mean_action = NumpyPolicy(policy)
    seen_steps: list[np.ndarray] = []

    def demonstrator(obs: np.ndarray, steps: np.ndarray) -> np.ndarray:
        seen_steps.append(steps)
        return mean_action(obs[None])[0]

    np.testing.assert_array_equal(
        evaluate_policy(demonstrator, "Hopper-v5", **kw), evaluate_policy(policy, "Hopper-v5", **kw)
    )
    assert [s.tolist() for s in seen_steps[:3]] == [[0, 0], [1, 1], [2, 2]]

    def sampling(obs: np.ndarray, steps: np.ndarray) -> np.ndarray:
        return mean_action(obs[None])[0] + 0.3 * torch.randn(len(obs), 3).numpy()

    torch.manual_seed(123)
    first = evaluate_policy(sampling, "Hopper-v5", **kw)
    after = torch.rand(1)
    np.testing.assert_array_equal(first, evaluate_policy(sampling, "Hopper-v5", **kw))
    torch.manual_seed(123)
    assert torch.rand(1) == after  # the caller's torch stream is left as it was
    assert not np.array_equal(first, evaluate_policy(demonstrator, "Hopper-v5", **kw))  # it did sample


def test_bfloat16_training_follows_float32_closely() -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(400, 4)).astype(np.float32)
    action = np.tanh(obs[:, :2] @ np.array([[0.8, -0.3], [0.2, 0.5]], np.float32))
    losses, weights = {}, {}
    for precision in ("float32", "bfloat16"):
        policy = small_policy(4, 2, 32, [0, 1])
        settings = BCSettings(300, 32, 3e-3, "sample", log_every=100, precision=precision)
        log = train_bc(policy, obs, action, weights=None, settings=settings, seed=0, desc="test")
        losses[precision] = np.array([row["loss"] for row in log])
        weights[precision] = policy.net.numpy_layers()[0][0]
    assert losses["float32"][-1] < losses["float32"][0] - 1.0  # it learns
    np.testing.assert_allclose(losses["bfloat16"], losses["float32"], atol=0.1)
    assert not np.array_equal(weights["bfloat16"], weights["float32"])  # autocast did run


def test_report_with_one_noise_space_and_seed_paired_deltas(tmp_path: Path) -> None:
    """metrics/offline.json holds exactly the configured noise spaces, and Δ pairs each seed with its own."""
    scores = {"bc-expert": [[10.0, 20.0], [30.0, 50.0]], "rail": [[20.0, 20.0], [40.0, 50.0]]}
    for method, per_seed in scores.items():
        cells = {"sigma=0.0": {"scores": per_seed, "returns": per_seed}}
        path = tmp_path / "data" / "evaluation" / "Hopper-v5" / f"{method}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"results": {"std": cells}}))
    params = Params(
        policy=PolicyConfig(methods=["bc-expert", "rail"]), evaluate=EvaluateConfig(noise_spaces=["std"])
    )
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        run_report(params, Path("metrics"), Path("reports"))
    finally:
        os.chdir(cwd)
    metrics = json.loads((tmp_path / "metrics" / "offline.json").read_text())
    assert list(metrics) == ["std"]
    assert metrics["std"]["Hopper-v5"]["rail"]["sigma=0.0"]["per_seed"] == [20.0, 45.0]
    report = (tmp_path / "reports" / "offline.md").read_text()
    # per-seed Δ = 5 and 5: mean +5, standard error 0
    assert "| Hopper-v5 | 0 | +5.0 ± 0.0 |" in report
