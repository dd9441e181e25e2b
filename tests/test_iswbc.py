"""ISWBC against its reference (liziniu/ISWBC, docs/baselines/iswbc.md): each loss piece by hand, its wiring
(negatives, network, weighting, settings), RAIL's discriminator unchanged, and a tiny run through the grid."""

from __future__ import annotations

import dataclasses
import math
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import rail.methods.discriminator as discriminator_module
from rail.config import DiscriminatorConfig, PolicyConfig
from rail.data.offline import OfflineData
from rail.errors import RailError
from rail.grid.executor import LocalExecutor
from rail.grid.run import run_grid
from rail.grid.spec import PaperConfig, data_spec, discriminator_cell, offline_cell
from rail.grid.store import ResultStore
from rail.methods.discriminator import DiscLoss, _interpolated_penalty, fit_discriminator
from rail.methods.losses import disc_loss, disc_loss_logits, iswbc_cost, one_centred_penalty
from rail.methods.offline import TrainingSet, fit, iswbc, method_settings
from rail.models.nets import Discriminator
from tests.test_grid import tiny_paper, tiny_params

LN3 = math.log(3)


def test_disc_loss_on_logits_by_hand() -> None:
    pos = torch.tensor([[0.0, LN3]])  # σ = 1/2, 3/4
    neg = torch.tensor([[0.0, -LN3]])  # σ = 1/2, 1/4
    # E_pos[−log σ] = (ln 2 + ln(4/3)) / 2 = (0.693147 + 0.287682) / 2 = 0.490415, and the same for
    # E_neg[−log(1 − σ)] by symmetry: 0.980829
    assert disc_loss_logits(pos, neg).item() == pytest.approx(0.9808293, abs=1e-6)
    # c = (2, 0) on the negatives: E_neg = (2 ln 2 + 0) / 2 = 0.693147; 0.490415 + 0.693147 = 1.183562
    assert disc_loss_logits(pos, neg, torch.tensor([[2.0, 0.0]])).item() == pytest.approx(1.1835618, abs=1e-6)
    # away from the clip it is RAIL's L_disc on d = σ(logit) ...
    assert disc_loss_logits(pos, neg).item() == pytest.approx(
        disc_loss(torch.sigmoid(pos), torch.sigmoid(neg)).item(), abs=1e-6
    )
    # ... but it does not saturate: a negative at logit 20 costs 20 + log(1 + e^−20) ≈ 20, where the
    # clipped d = 0.99 stops at −log 0.01 = 4.605 (and gives no gradient)
    sure = torch.tensor([[20.0]])
    assert disc_loss_logits(torch.tensor([[LN3]]), sure).item() == pytest.approx(0.287682 + 20.0, abs=1e-4)


def test_iswbc_cost_by_hand() -> None:
    logit = torch.tensor([0.0, 100.0, -100.0], dtype=torch.float64, requires_grad=True)
    cost = iswbc_cost(logit)
    # σ = 1/2: log(1/0.501 − 1 + 0.001) = log(0.997008) = −0.0029965
    # σ = 1: log(1/1.001 − 1 + 0.001) = log(9.99e−7) = −13.81651; σ = 0: log(1/0.001 − 1 + 0.001) = 6.906756
    np.testing.assert_allclose(cost.detach().numpy(), [-0.0029965, -13.81651, 6.906756], rtol=1e-5)
    # d cost / d logit at 0 = −(1/0.501²) · σ(1 − σ) / 0.997008 = −3.984048 · 0.25 / 0.997008 = −0.999001
    (grad,) = torch.autograd.grad(cost[0], logit)
    assert grad[0].item() == pytest.approx(-0.9990010, abs=1e-6)


def test_one_centred_penalty_by_hand() -> None:
    grad = torch.tensor([[[3.0, 4.0], [0.6, 0.8]]])  # norms 5 and 1 (ε = 1.2e−7 moves them by < 1e−6)
    assert one_centred_penalty(grad).item() == pytest.approx(((5 - 1) ** 2 + 0) / 2, abs=1e-5)  # 8
    # a flat discriminator pays (0 − 1)² = 1: the penalty pulls slopes to 1, where the zero-centred form
    # E‖∇ logit‖² pulls them to 0 (the old iswbc, which could then not tell the tiers apart)
    assert one_centred_penalty(torch.zeros(1, 3, 2)).item() == pytest.approx(1.0, abs=1e-6)


def _linear_discriminator(weight: list[float], bias: float, obs_std: float) -> Discriminator:
    """logit = weight · (z(s), a) + bias, with s 2-dim (std obs_std) and a 1-dim."""
    disc = Discriminator(
        n_models=1,
        obs_dim=2,
        act_dim=1,
        hidden=[],
        seeds=[0],
        obs_mean=np.zeros(2),
        obs_std=np.full(2, obs_std),
        clip=1e-3,
    )
    with torch.no_grad():
        disc.net.weights[0].copy_(torch.tensor(weight).reshape(1, 3, 1))
        disc.net.biases[0].fill_(bias)
    return disc


def test_interpolated_penalty_is_on_the_z_scored_input_at_the_interpolates() -> None:
    # every row the same point x = (z(s), a) = (1, 0, 0.5) (s = (2, 0), std 2): the interpolates are x too;
    # weight (0, 2, 0) · x + bias 0 = 0 there, so ∇_x cost = cost'(0) · weight = −0.999001 · (0, 2, 0):
    # norm 1.998002, penalty (1.998002 − 1)² = 0.996008. With respect to the raw s it would be half as
    # steep (std 2): norm 0.999, penalty 1e−6
    disc = _linear_discriminator([0.0, 2.0, 0.0], 0.0, obs_std=2.0)
    obs, act = torch.tensor([2.0, 0.0]).expand(1, 4, 2), torch.full((1, 4, 1), 0.5)
    gp = _interpolated_penalty(disc, (obs, act), (obs, act), torch.Generator().manual_seed(0))
    assert gp.item() == pytest.approx(0.996008, abs=1e-5)
    gp.sum().backward()  # the penalty trains the network (double backward)
    assert disc.net.weights[0].grad is not None and disc.net.weights[0].grad.abs().sum() > 0


def test_interpolates_lie_between_positives_and_negatives() -> None:
    # logit = weight · x: positives at a = 1, negatives at a = 0 (weight on a only), so the mixed points'
    # logits are u (first half) and 0 (second half: negative with shuffled negative): with weight 3 on a,
    # slopes 3 · |cost'(3u)| and 3 · 0.999 — the second half's penalty is (2.997 − 1)² = 3.988
    disc = _linear_discriminator([0.0, 0.0, 3.0], 0.0, obs_std=1.0)
    zeros = torch.zeros(1, 64, 2)
    pos, neg = (zeros, torch.ones(1, 64, 1)), (zeros, torch.zeros(1, 64, 1))
    gp = _interpolated_penalty(disc, pos, neg, torch.Generator().manual_seed(0)).item()
    u = torch.rand(1, 64, 1, generator=torch.Generator().manual_seed(0)).squeeze(-1)
    logit = (3 * u).requires_grad_(True)
    (slope,) = torch.autograd.grad(iswbc_cost(logit).sum(), logit)
    first = ((3 * slope.abs() - 1) ** 2).mean().item()
    assert gp == pytest.approx((first + (3 * 0.9990010 - 1) ** 2) / 2, abs=1e-4)


def _synthetic() -> tuple[OfflineData, Any]:
    """72 rows (24 expert, 48 supplementary), 3-dim states and 2-dim actions, a quarter held out."""
    rng = np.random.default_rng(0)
    ne, ns = 24, 48
    obs = np.concatenate([rng.normal(1.0, 1.0, (ne, 3)), rng.normal(0.0, 1.0, (ns, 3))]).astype(np.float32)
    act = np.concatenate([rng.normal(0.5, 0.1, (ne, 2)), rng.uniform(-1, 1, (ns, 2))]).astype(np.float32)
    tier = np.array([0] * ne + [1] * ns, np.int8)
    episode = np.arange(ne + ns) // 6
    ends = np.r_[episode[1:] != episode[:-1], True]
    data = OfflineData(
        obs,
        act,
        tier,
        episode,
        ["expert", "random"],
        "synthetic",
        obs,
        np.zeros_like(ends),
        ends,
        "x",
        "tiny",
    )
    eta = rng.uniform(0.05, 0.95, ne + ns)
    density = types.SimpleNamespace(
        eta=eta,
        log_ratio=np.log(eta / (1 - eta)),
        holdout=np.arange(ne + ns) % 4 == 0,
        obs_mean=obs.mean(0),
        obs_std=obs.std(0),
    )
    return data, density


TINY = DiscriminatorConfig(steps=25, batch_size=8, lr=1e-3, hidden=[8, 8], lambda_warm_steps=10, log_every=10)


RAIL, RAIL_C, OLD_ISWBC = DiscLoss(True, 0.0), DiscLoss(True, 0.0), DiscLoss(False, 1.0)


# d from the code before the ISWBC audit (commit c76927d; on the machine that recorded them, the new code gives
# the same bytes): its first three rows and its mean, per seed. A tolerance, not bytes: another CPU rounds the
# matmuls differently (README, "What reproduces"); a changed loss moves these by far more than 1e-5.
BEFORE = {
    "rail": (
        [[0.47590694, 0.46227592, 0.5308724], [0.46107769, 0.46726033, 0.45947322]],
        [0.44774462, 0.46202716],
    ),
    "rail-density-ratio": (
        [[0.45762807, 0.44308558, 0.51543778], [0.44972533, 0.45583493, 0.44916889]],
        [0.43152901, 0.45203541],
    ),
    "old-iswbc-loss": (
        [[0.48525566, 0.45845792, 0.52289855], [0.56016392, 0.55555123, 0.56462234]],
        [0.46209202, 0.54037249],
    ),
}


@pytest.mark.parametrize(
    ("case", "method", "loss", "supp_weight"),
    [
        ("rail", "rail", RAIL, "one"),
        ("rail-density-ratio", "rail", RAIL_C, "density_ratio"),
        ("old-iswbc-loss", "iswbc", OLD_ISWBC, "one"),
    ],
)
def test_rails_discriminator_gives_the_same_d_as_before(
    case: str, method: str, loss: DiscLoss, supp_weight: str
) -> None:
    data, density = _synthetic()
    cfg = dataclasses.replace(TINY, supp_weight=supp_weight)
    d = fit_discriminator(data, density, method, loss, cfg, seeds=[0, 1], desc="t").d  # type: ignore[arg-type]
    assert d.shape == (2, 72) and d.dtype == np.float64
    rows, means = BEFORE[case]
    np.testing.assert_allclose(d[:, :3], rows, rtol=1e-5)
    np.testing.assert_allclose(d.mean(axis=1), means, rtol=1e-5)


def _captured(monkeypatch: pytest.MonkeyPatch, loss: DiscLoss) -> dict[str, Any]:
    """What fit_discriminator hands train_discriminator (training skipped: the wiring only)."""
    seen: dict[str, Any] = {}

    def fake(disc: Discriminator, **kwargs: Any) -> list[dict[str, float]]:
        seen.update(kwargs, disc=disc)
        return [{}]

    monkeypatch.setattr(discriminator_module, "train_discriminator", fake)
    data, density = _synthetic()
    fit_discriminator(data, density, "x", loss, TINY, seeds=[0], desc="t")  # type: ignore[arg-type]
    return seen


def test_iswbcs_negatives_network_and_batch_are_its_own(monkeypatch: pytest.MonkeyPatch) -> None:
    rail = _captured(monkeypatch, DiscLoss(True, 0.0))
    # 72 rows, 18 held out (every 4th): 18 expert and 36 supplementary train rows
    assert len(rail["expert"].obs) == 18 and len(rail["supp"].obs) == 36  # RAIL: D_S
    assert rail["disc"].net.sizes == [5, 8, 8, 1] and rail["disc"].clip == 0.01
    assert rail["settings"].batch_size == 8 and rail["settings"].lr == 1e-3
    own = _captured(monkeypatch, iswbc.discriminator_loss(TINY, iswbc.Settings()))
    assert len(own["expert"].obs) == 18 and len(own["supp"].obs) == 54  # the union D_E ∪ D_S
    assert own["disc"].net.sizes == [5, 256, 256, 1] and own["disc"].clip == 1e-3
    assert own["settings"].batch_size == 256 and own["settings"].lr == 3e-4
    loss = own["settings"].loss
    assert (loss.regularise, loss.grad_penalty, loss.penalty, loss.from_logits) == (
        False,
        1.0,
        "one_centred",
        True,
    )


def test_iswbc_multiplies_w_into_bc_unless_its_row_names_another_weighting(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[str] = []
    monkeypatch.setattr(
        iswbc, "weighted_clone", lambda train, disc, weighting, *a, **k: seen.append(weighting)
    )
    cfg = PolicyConfig()  # weighting: sample (RAIL's)
    train = TrainingSet(*_synthetic())  # type: ignore[arg-type]
    for name in ("iswbc", "iswbc-sample"):
        fit(name, train, cfg, seeds=[0], options=method_settings(name, {}), desc="t")
    fit("iswbc", train, cfg, seeds=[0], options=None, desc="t")  # no settings: the policy group's
    assert seen == ["multiply", "sample", "sample"]


def test_iswbc_settings_are_checked_and_key_only_iswbcs_cells() -> None:
    with pytest.raises(RailError, match=r"field 'methods\.iswbc\.clip': must be in \(0, 0\.5\)"):
        method_settings("iswbc", {"iswbc": {"clip": 0.7}})
    with pytest.raises(RailError, match=r"'methods\.iswbc\.negatives': 'D_S' is not one of"):
        method_settings("iswbc", {"iswbc": {"negatives": "D_S"}})
    params = tiny_params()
    data = data_spec(params, "Hopper-v5")
    moved = dataclasses.replace(params, methods={"iswbc": {"lr": 1e-4}})
    for make in (discriminator_cell, offline_cell):
        assert make(moved, data, "rail", (0,)).key == make(params, data, "rail", (0,)).key
        assert "method" not in make(params, data, "rail", (0,)).settings
        assert make(moved, data, "iswbc", (0,)).key != make(params, data, "iswbc", (0,)).key
    cell = discriminator_cell(params, data, "iswbc", (0,))
    assert cell.settings["method"]["negatives"] == "all"  # the grid's discriminate task reads them


@pytest.mark.agents
def test_iswbc_through_the_grid(agents_dir: Path, tmp_path: Path) -> None:
    params = tiny_params(agents_dir)
    paper = dataclasses.replace(
        tiny_paper(tmp_path / "results"),
        seeds=[0, 1],
        methods=["bc-expert", "iswbc"],
        coverage=dataclasses.replace(PaperConfig().coverage, sets={}),
        discriminator_sizes=dataclasses.replace(PaperConfig().discriminator_sizes, expert_episodes=[]),
        online=dataclasses.replace(PaperConfig().online, methods=[]),
    )
    work = run_grid(paper, params, LocalExecutor(), log=lambda _: None)
    store = ResultStore(Path(paper.results))
    cells = {(c.kind, c.method): c for c in work.cells}
    disc = store.load(cells["discriminator", "iswbc"])
    assert disc is not None and disc["report"]["effective_per_batch_64"] > 0
    result = store.load(cells["offline", "iswbc"])
    assert result is not None
    for space in params.evaluate.noise_spaces:
        for sigma in params.evaluate.sigmas:
            scores = np.array(result["evaluation"][space][f"sigma={sigma}"]["scores"])
            assert scores.shape == (2, params.evaluate.episodes) and np.isfinite(scores).all()
