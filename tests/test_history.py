"""The history policy (`bc-history`): its training windows, the same windows at test time, its file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from rail.config import PolicyConfig
from rail.errors import RailError
from rail.evaluation import evaluate_policy
from rail.methods.offline import fit, method_settings
from rail.models.estimators import check_policy_input, load_estimator, save_estimator
from rail.models.history import History, HistorySpec, NoisyWindows, window_rows
from tests.test_dynamics import synthetic, training_set


def test_windows_stay_in_their_episode_and_repeat_its_first_observation() -> None:
    idx, past = window_rows(np.array([7, 7, 7, 7, 9, 9]), 3)
    assert idx.tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [4, 4, 4], [4, 4, 5]]
    assert past.tolist() == [[-1, -1], [-1, 0], [0, 1], [1, 2], [-1, -1], [-1, 4]]


def windows(obs: np.ndarray, action: np.ndarray, episode: np.ndarray, **kw: float) -> NoisyWindows:
    spec = HistorySpec(3, action.shape[1])
    idx, past = window_rows(episode, spec.window)
    return NoisyWindows(
        *(torch.as_tensor(a) for a in (obs, action, idx, past)),
        spec,
        generator=torch.Generator().manual_seed(0),
        **kw,  # type: ignore[arg-type]
    )


def test_the_policy_sees_at_test_time_the_windows_it_was_trained_on() -> None:
    rng = np.random.default_rng(0)
    obs, action = rng.normal(size=(12, 4)), rng.normal(size=(12, 2))
    episode = np.repeat([0, 1], 6)
    train = windows(obs, action, episode, sigma_max=0.3, clean=1.0)(torch.arange(12)).numpy()
    for e in (0, 1):
        rows = np.flatnonzero(episode == e)
        history = HistorySpec(3, 2).start()
        seen = [history.reset(obs[rows[0]][None])]
        seen += [history.step(action[r - 1][None], obs[r][None], np.ones(1, bool)) for r in rows[1:]]
        np.testing.assert_allclose(np.concatenate(seen), train[rows], rtol=0, atol=1e-12)


def test_each_window_has_one_noise_level_drawn_up_to_sigma_max() -> None:
    obs = np.zeros((4000, 5))
    draw = windows(obs, np.zeros((4000, 2)), np.arange(4000), sigma_max=0.2, clean=0.25)
    noise = draw(torch.arange(4000)).numpy()[:, : 3 * 5]  # zero observations: the inputs are the noise
    level = noise.std(1)
    assert abs((level == 0).mean() - 0.25) < 0.03  # the clean share
    noisy = noise[level > 0]
    assert noisy.std(1).max() < 0.2 * 1.6  # 15 draws of one σ ≤ 0.2 per window
    np.testing.assert_allclose((noisy**2).mean(), 0.2**2 / 3, rtol=0.05)  # E s² for s ~ U[0, 0.2]
    assert not np.array_equal(draw(torch.arange(4000)).numpy(), draw(torch.arange(4000)).numpy())


def test_bc_history_trains_on_windows_and_plays_the_evaluation(tmp_path: Path) -> None:

    data = synthetic(obs_dim=11, act_dim=3)  # Hopper's dims
    train = training_set(data, holdout=data.episode == 0)
    cfg = PolicyConfig(steps=6, batch_size=16, log_every=3, hidden=[16])
    options = method_settings("bc-history", {"bc-history": {"window": 4}})
    fitted = fit("bc-history", train, cfg, seeds=[0, 1], options=options, desc="history")
    assert fitted.estimator == HistorySpec(4, 3) and fitted.policy.kwargs["obs_dim"] == 4 * 11 + 3 * 3
    assert fitted.rows == (data.is_expert & (data.episode != 0)).sum()
    one = fit(
        "bc-history-one", train, cfg, seeds=[0, 1], options=method_settings("bc-history-one", {}), desc="1"
    )
    assert one.policy.kwargs["obs_dim"] == 11
    kw = dict(sigma=0.1, space="raw", obs_std=np.ones(11), episodes=2, seed=0)
    returns = evaluate_policy(fitted.policy, "Hopper-v5", estimator=fitted.estimator, **kw)
    assert returns.shape == (2, 2) and np.isfinite(returns).all()
    path = tmp_path / "estimator.pt"
    save_estimator(path, fitted.estimator)
    assert load_estimator(path, obs_dim=11, act_dim=3, seeds=[0, 1]) == fitted.estimator
    with pytest.raises(RailError, match="past_actions"):
        load_estimator(path, obs_dim=11, act_dim=2, seeds=[0, 1])
    check_policy_input(path, 53, fitted.estimator, 11)
    with pytest.raises(RailError, match=r"obs_dim.*53"):
        check_policy_input(path, 11, fitted.estimator, 11)


def test_history_estimator_keeps_ended_episodes_windows_shape() -> None:
    history = History(HistorySpec(2, 1))
    first = history.reset(np.zeros((2, 3, 4)))
    later = history.step(np.ones((2, 3, 1)), np.ones((2, 3, 4)), np.ones((2, 3), bool))
    assert first.shape == later.shape == (2, 3, 9)
    np.testing.assert_array_equal(later[..., :4], 0)
    np.testing.assert_array_equal(later[..., 4:], 1)


def test_a_window_of_one_without_noise_is_bc_expert_to_the_bit() -> None:

    data = synthetic(obs_dim=11, act_dim=3)
    train = training_set(data, holdout=data.episode == 0)
    cfg = PolicyConfig(steps=20, batch_size=16, log_every=10, hidden=[16])
    plain = method_settings("bc-history", {"bc-history": {"window": 1, "sigma_max": 0.0}})
    history = fit("bc-history", train, cfg, seeds=[0, 1], options=plain, desc="history").policy
    expert = fit("bc-expert", train, cfg, seeds=[0, 1], options=None, desc="expert").policy
    for (name, a), b in zip(history.state_dict().items(), expert.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
