"""The offline objectives against values computed by hand on tiny inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rail.errors import RailError
from rail.methods.bc import IndexSampler
from rail.methods.losses import (
    bc_weights,
    disc_loss,
    eta_hat,
    reg_lambda,
    reg_loss,
    sampling_weights,
    weighted_nll,
)
from rail.models.nets import Discriminator


def test_eta_hat_is_a_log_space_sigmoid_that_never_underflows() -> None:
    log_e = np.array([0.0, math.log(3.0), -1e5, 0.0])
    log_s = np.array([0.0, 0.0, 0.0, -1e5])
    eta = eta_hat(log_e, log_s)
    np.testing.assert_allclose(eta[:2], [0.5, 0.75])
    assert eta[2] == 0.0 or eta[2] < 1e-300  # p_E/(p_E+p_S) for a log-ratio of -1e5: no NaN, no warning
    assert eta[3] == 1.0
    # the naive exp/exp form is what underflows: exp(-800) is 0 in float64, so 0/0 would be NaN
    with np.errstate(all="raise"):
        np.testing.assert_allclose(eta_hat(np.array([-800.0]), np.array([-801.0])), [1 / (1 + math.exp(-1))])


def test_lambda_schedule() -> None:
    assert reg_lambda(1) == 1.0 and reg_lambda(10_000) == 1.0
    assert reg_lambda(10_001) == pytest.approx(1 / (1 + math.log(2)))  # SPEC: 1/(1 + ln(t - 9999))
    assert reg_lambda(20_000) == pytest.approx(1 / (1 + math.log(10_001)))
    assert reg_lambda(50, warm_steps=10) == pytest.approx(1 / (1 + math.log(41)))


def test_disc_loss_and_regulariser_by_hand() -> None:
    d_e = torch.tensor([[0.9, 0.5]])
    d_s = torch.tensor([[0.2, 0.6]])
    expected = -(math.log(0.9) + math.log(0.5)) / 2 - (math.log(0.8) + math.log(0.4)) / 2
    assert float(disc_loss(d_e, d_s)) == pytest.approx(expected)
    c = torch.tensor([[2.0, 0.0]])
    assert float(disc_loss(d_e, d_s, c)) == pytest.approx(
        -(math.log(0.9) + math.log(0.5)) / 2 - math.log(0.8)
    )
    eta = torch.tensor([[1.0, 0.5]])
    assert float(reg_loss(torch.tensor([[0.9, 0.1]]), eta)) == pytest.approx((0.01 + 0.16) / 2)


def test_discriminator_output_is_clipped() -> None:
    disc = Discriminator(
        n_models=2,
        obs_dim=3,
        act_dim=1,
        hidden=[8],
        seeds=[0, 1],
        obs_mean=np.zeros(3),
        obs_std=np.ones(3),
        clip=0.01,
    )
    with torch.no_grad():
        disc.net.biases[-1].fill_(100.0)
        hi = disc(torch.zeros(2, 4, 3), torch.zeros(2, 4, 1))
        disc.net.biases[-1].fill_(-100.0)
        lo = disc(torch.zeros(2, 4, 3), torch.zeros(2, 4, 1))
    assert torch.all(hi == 0.99) and torch.all(lo == 0.01) and hi.shape == (2, 4)


def test_weights_and_their_three_uses() -> None:
    np.testing.assert_allclose(bc_weights(np.array([0.5, 0.99, 0.01, 0.75])), [1.0, 99.0, 1 / 99, 3.0])
    nll = torch.tensor([[1.0, 2.0, 3.0]])
    w = torch.tensor([[1.0, 0.0, 2.0]])
    assert float(weighted_nll(nll, w, "multiply")) == pytest.approx((1 + 0 + 6) / 3)
    assert float(weighted_nll(nll, w, "normalize")) == pytest.approx((1 + 0 + 6) / 3 / 1.0)
    assert float(weighted_nll(nll, 2 * w, "normalize")) == pytest.approx(7 / 3)  # invariant to the scale of w
    assert float(weighted_nll(nll, w, "sample")) == pytest.approx(2.0)
    assert float(weighted_nll(nll, None, "multiply")) == pytest.approx(2.0)


def test_sampling_weights_of_the_two_options() -> None:
    w = bc_weights(
        np.array([[0.5, 0.99, 0.01, 0.75], [0.9, 0.2, 0.6, 0.4]])
    )  # [[1, 99, 1/99, 3], [9, ¼, 1.5, ⅔]]
    np.testing.assert_array_equal(sampling_weights(w, "sample", cap=2.0, filter_d=0.5), w)
    np.testing.assert_allclose(
        sampling_weights(w, "capped", cap=2.0, filter_d=0.5), [[1, 2, 1 / 99, 2], [2, 0.25, 1.5, 2 / 3]]
    )
    np.testing.assert_array_equal(
        sampling_weights(w, "filter", cap=2.0, filter_d=0.5), [[0, 1, 0, 1], [1, 0, 1, 0]]
    )
    np.testing.assert_array_equal(
        sampling_weights(w, "filter", cap=2.0, filter_d=0.7), [[0, 1, 0, 1], [1, 0, 0, 0]]
    )
    with pytest.raises(RailError, match="accepts no row"):
        sampling_weights(w, "filter", cap=2.0, filter_d=0.995)


def test_sampling_draws_rows_in_proportion_to_their_weight() -> None:
    weights = np.array([[1.0, 0.0, 3.0, 0.0], [0.0, 1.0, 0.0, 1.0]])
    sampler = IndexSampler(2, 4, weights, torch.Generator().manual_seed(0))
    idx = sampler(40_000).numpy()
    counts = np.stack([np.bincount(row, minlength=4) for row in idx]) / 40_000
    np.testing.assert_allclose(counts, [[0.25, 0, 0.75, 0], [0, 0.5, 0, 0.5]], atol=0.01)
