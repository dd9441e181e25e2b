from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from sklearn.mixture import GaussianMixture

from rail.errors import RailError
from rail.models.density import GMMDensity, InclusionTable, fit_gmm, zscore_stats
from rail.models.mlp import StackedMLP, numpy_forward
from rail.models.nets import load_model, save_model
from tests.conftest import small_policy


def test_a_seed_gives_the_same_model_in_any_stack() -> None:
    x = torch.randn(1, 5, 4)
    alone = StackedMLP(1, [4, 16, 2], seeds=[7])
    stacked = StackedMLP(3, [4, 16, 2], seeds=[1, 7, 9])
    torch.testing.assert_close(alone(x)[0], stacked(x.expand(3, -1, -1))[1])
    assert not torch.allclose(stacked(x.expand(3, -1, -1))[0], stacked(x.expand(3, -1, -1))[1])


@pytest.mark.parametrize("module", ["rail.grid.tasks", "rail.stages.policy", "rail.stages.online"])
def test_training_processes_flush_subnormal_floats(module: str) -> None:
    """Subnormals (the weights of dead units under weight decay) slow x86 arithmetic ~7x; every entry point of
    training must import the setting."""
    probe = "import torch; print((torch.tensor(1e-20) * 1e-19).item() == 0.0)"  # 1e-39: subnormal
    run = subprocess.run(
        [sys.executable, "-c", f"import {module}; {probe}"], capture_output=True, text=True, check=True
    )
    assert run.stdout.strip() == "True", run.stderr
    plain = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert plain.stdout.strip() == "False"  # the probe can fail: torch alone keeps subnormals


def test_numpy_forward_matches_torch() -> None:
    net = StackedMLP(2, [4, 32, 32, 3], seeds=[0, 1])
    x = np.random.default_rng(0).normal(size=(2, 6, 4)).astype(np.float32)
    np.testing.assert_allclose(
        numpy_forward(net.numpy_layers(), x), net(torch.as_tensor(x)).detach().numpy(), rtol=1e-5, atol=1e-5
    )


def test_an_ensemble_seed_acts_with_its_members_mean_and_member_zero_is_the_plain_policy(tmp_path) -> None:
    from rail.models.nets import GaussianPolicy, select_model
    from rail.models.numpy_nets import NumpyPolicy

    kw = small_policy(3, 2, 8, [4, 6]).kwargs
    plain = GaussianPolicy(**{**kw, "obs_mean": np.zeros(3), "obs_std": np.ones(3)})
    ensemble = GaussianPolicy(**{**kw, "obs_mean": np.zeros(3), "obs_std": np.ones(3), "members": 3})
    assert ensemble.net.n_models == 6 and ensemble.n_seeds == 2
    obs = np.random.default_rng(0).normal(size=(2, 5, 3))
    with torch.no_grad():
        mu = ensemble(torch.as_tensor(np.repeat(obs, 3, axis=0), dtype=torch.float32))[0].numpy()
        torch.testing.assert_close(
            ensemble.net.weights[0][[0, 3]], plain.net.weights[0]
        )  # member 0: the seed's
    want = mu.reshape(2, 3, 5, 2).mean(1)
    np.testing.assert_allclose(NumpyPolicy(ensemble)(obs), want, rtol=1e-5, atol=1e-6)
    assert not np.allclose(want, mu.reshape(2, 3, 5, 2)[:, 0], atol=1e-3)  # the members differ
    one = select_model(ensemble, 1)  # seed 6 with its three members
    np.testing.assert_allclose(NumpyPolicy(one)(obs[1:]), want[1:], rtol=1e-5, atol=1e-6)
    save_model(tmp_path / "e.pt", ensemble)
    back = load_model(tmp_path / "e.pt", obs_dim=3)
    np.testing.assert_allclose(NumpyPolicy(back)(obs), want, rtol=1e-5, atol=1e-6)
    with pytest.raises(RailError, match="one network"):
        NumpyPolicy(ensemble).act(obs[0, 0], np.zeros(2), -np.ones(2), np.ones(2))


def test_a_digest_tells_weights_apart_by_one_bit_and_sees_every_part() -> None:
    from rail.models.history import HistorySpec
    from rail.models.nets import digest, select_model

    policy = small_policy(3, 2, 8, [4, 6])
    first = digest(select_model(policy, 0))
    assert first == digest(select_model(policy, 0)) and first != digest(select_model(policy, 1))
    with torch.no_grad():  # the last bit of one weight
        w = policy.net.weights[0]
        w[0, 0, 0] = torch.nextafter(w[0, 0, 0], torch.tensor(1.0))
    assert digest(select_model(policy, 0)) != first and len(first) == 16
    window = HistorySpec(window=8, past_actions=2)
    assert digest(policy, window) != digest(policy, HistorySpec(window=8, past_actions=0))
    assert digest(policy, window) != digest(window, policy) and digest(policy, None) != digest(policy)


def test_gaussian_log_prob_by_hand() -> None:
    policy = small_policy(2, 1, 4, [0])
    with torch.no_grad():
        for w in policy.net.weights:
            w.zero_()
        policy.net.biases[-1].copy_(torch.tensor([[[0.5, np.log(2.0)]]]))  # mean 0.5, std 2
    lp = policy.log_prob(torch.zeros(1, 1, 2), torch.tensor([[[1.5]]]))
    expected = -0.5 * (1.0 / 2) ** 2 - np.log(2.0) - 0.5 * np.log(2 * np.pi)
    assert float(lp) == pytest.approx(expected, rel=1e-6)


def test_saved_models_are_rebuilt_and_dims_are_checked(tmp_path) -> None:
    policy = small_policy(3, 2, 8, [0, 1], obs_mean=np.ones(3), obs_std=np.full(3, 2.0))
    save_model(tmp_path / "p.pt", policy, {"method": "x"})
    back = load_model(tmp_path / "p.pt", obs_dim=3)
    obs = torch.randn(2, 4, 3)
    torch.testing.assert_close(back(obs)[0], policy(obs)[0])
    assert back.extra == {"method": "x"}
    with pytest.raises(RailError, match="field 'obs_dim' is 3, the dataset in use has 11"):
        load_model(tmp_path / "p.pt", obs_dim=11)
    (tmp_path / "bad.pt").write_bytes(b"junk")
    with pytest.raises(RailError, match="not a rail model file"):
        load_model(tmp_path / "bad.pt")


def test_gmm_log_density_equals_scikit_learn() -> None:
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.normal(size=(500, 3)), rng.normal(3, 0.5, size=(500, 3))])
    gmm = GaussianMixture(2, covariance_type="full", random_state=0).fit(z)
    ours = GMMDensity(np.log(gmm.weights_), gmm.means_, gmm.precisions_cholesky_)
    np.testing.assert_allclose(ours.log_density(z[:50]), gmm.score_samples(z[:50]), rtol=1e-10, atol=1e-10)


def test_bic_picks_the_true_number_of_components() -> None:
    rng = np.random.default_rng(1)
    z = np.concatenate([rng.normal(-4, 1, (800, 2)), rng.normal(4, 1, (800, 2))])
    _, report = fit_gmm(z, components=[1, 2, 6], seed=0, reg_covar=1e-6, name="test")
    assert report["components"] == 2 and set(report["bic"]) == {1, 2, 6}


def test_degenerate_gmm_fit_is_a_clear_error() -> None:
    z = np.zeros((50, 3))
    with pytest.raises(RailError, match=r"raise 'density\.reg_covar'"):
        fit_gmm(z, components=[2], seed=0, reg_covar=0.0, name="flat states")


def test_inclusion_probability_on_a_known_distribution() -> None:
    """For X ~ N(0, 1) scored by its own density, P(s) = min(1, F(log p(s)) / α)."""
    rng = np.random.default_rng(2)
    held_out = rng.normal(size=20_000)
    log_p = -0.5 * held_out**2
    table = InclusionTable(np.sort(log_p), alpha=0.5)
    probs = table.probability(-0.5 * np.array([0.0, 0.6745, 1.6449, 2.5758, 10.0]) ** 2)
    # |s| = 0 is the most typical state; |s| = 0.6745 is the median log-density (F = 0.5 -> P = 1);
    # |s| = 1.645 has F = 0.1 -> P = 0.2; |s| = 2.576 has F = 0.01 -> 0.02; far outside: 0
    np.testing.assert_allclose(probs, [1.0, 1.0, 0.2, 0.02, 0.0], atol=0.01)


def test_zscore_keeps_constant_dimensions_finite() -> None:
    obs = np.stack([np.arange(5.0), np.full(5, 3.0)], axis=1)
    mean, std = zscore_stats(obs)
    assert std[1] == 1.0 and mean[1] == 3.0 and std[0] == pytest.approx(np.arange(5.0).std())
