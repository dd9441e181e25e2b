"""DWBC (ryanxhr/DWBC): its PU loss and policy weights against hand-computed values and a transcription of
the reference's lines, its training loop on a tiny synthetic set, its settings, and a tiny grid run."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from rail.config import Params, PolicyConfig, from_dict
from rail.data.offline import OfflineData
from rail.errors import RailError
from rail.methods.offline import TrainingSet, dwbc, fit, method_settings
from rail.methods.offline.dwbc import Settings, policy_loss, policy_weights, pu_loss, rescale_log_pi

ALPHA, ETA = 7.5, 0.5


def reference_losses(
    d_e: torch.Tensor, d_o: torch.Tensor, log_pi_e: torch.Tensor, log_pi_o: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """algos/DWBC.py:130-148 as written there (one model, log π already summed over dims)."""
    d_loss = torch.mean(-torch.log(d_e) + (-torch.log(1 - d_o) / ETA + torch.log(1 - d_e)))
    d_e_clip, d_o_clip = d_e.clone(), d_o.clone()
    d_o_clip[d_o_clip < 0.5] = 0.0
    bc_loss = -log_pi_e
    corr_loss_e = -log_pi_e * (ETA / (d_e_clip * (1.0 - d_e_clip)) + 1.0)
    corr_loss_o = -log_pi_o * (1.0 / (1.0 - d_o_clip) - 1.0)
    return d_loss, ALPHA * torch.mean(bc_loss) - torch.mean(corr_loss_e) + torch.mean(corr_loss_o)


def test_pu_loss_by_hand() -> None:
    d_e, d_o = torch.tensor([[0.5, 0.8]]), torch.tensor([[0.2, 0.5]])
    # E_E[−log d]        = (ln 2 + ln 1.25) / 2 = 0.458145
    # E_O[−log(1 − d)]/η = (ln 1.25 + ln 2) / 2 / 0.5 = 0.916291
    # E_E[−log(1 − d)]   = (ln 2 + ln 5) / 2 = 1.151293
    # L_D = 0.458145 + 0.916291 − 1.151293 = ln 5 − 2 ln 2 = ln 1.25 = 0.223144
    assert pu_loss(d_e, d_o, ETA).item() == pytest.approx(math.log(1.25), abs=1e-6)
    # without PU (--no_pu): 0.458145 + 0.458145 = ln 2.5
    assert pu_loss(d_e, d_o, ETA, pu=False).item() == pytest.approx(math.log(2.5), abs=1e-6)


def test_policy_weights_by_hand() -> None:
    d_e = torch.tensor([[0.5, 0.9, 0.1]])
    d_o = torch.tensor([[0.1, 0.4999, 0.5, 0.75, 0.9]])
    w_e, w_o = policy_weights(d_e, d_o, alpha=ALPHA, eta=ETA, accept_d=0.5)
    # D_E: α − η/(d(1 − d)) − 1; d = 0.5: 7.5 − 0.5/0.25 − 1 = 4.5; d = 0.9 or 0.1: 7.5 − 0.5/0.09 − 1 = 17/18
    assert w_e[0].tolist() == pytest.approx([4.5, 17 / 18, 17 / 18], abs=1e-5)
    # D_O: d < 0.5 is set to 0 (DWBC.py:143), so 1/(1 − 0) − 1 = 0; else 1/(1 − d) − 1 = d/(1 − d):
    # 0.5 -> 1 (kept: the test is d < 0.5), 0.75 -> 3, 0.9 -> 9
    assert w_o[0].tolist() == pytest.approx([0.0, 0.0, 1.0, 3.0, 9.0], abs=1e-5)


def test_policy_loss_by_hand_and_as_the_reference_writes_it() -> None:
    d_e, d_o = torch.tensor([[0.5, 0.9]]), torch.tensor([[0.3, 0.75]])
    nll_e, nll_o = torch.tensor([[1.0, 2.0]]), torch.tensor([[3.0, 4.0]])
    w_e, w_o = policy_weights(d_e, d_o, alpha=ALPHA, eta=ETA, accept_d=0.5)
    # w_E = [4.5, 17/18], w_O = [0, 3]: (4.5·1 + 17/18·2)/2 + (0·3 + 3·4)/2 = 3.194444 + 6 = 9.194444
    # the reference's form: 7.5·1.5 − (1·3 + 2·(50/9 + 1))/2 + 6 = 11.25 − 8.055556 + 6 = 9.194444
    assert policy_loss(nll_e, nll_o, w_e, w_o).item() == pytest.approx(9.194444, abs=1e-5)
    # against the transcription of DWBC.py on random inputs, per model of a stack of 3
    g = torch.Generator().manual_seed(0)
    d_e, d_o = 0.1 + 0.8 * torch.rand(3, 16, generator=g), 0.1 + 0.8 * torch.rand(3, 16, generator=g)
    lp_e, lp_o = -5 * torch.rand(3, 16, generator=g), -5 * torch.rand(3, 16, generator=g)
    w_e, w_o = policy_weights(d_e, d_o, alpha=ALPHA, eta=ETA, accept_d=0.5)
    ours_d, ours_p = pu_loss(d_e, d_o, ETA), policy_loss(-lp_e, -lp_o, w_e, w_o)
    for k in range(3):
        ref_d, ref_p = reference_losses(d_e[k], d_o[k], lp_e[k], lp_o[k])
        assert ours_d[k].item() == pytest.approx(ref_d.item(), rel=1e-5)
        assert ours_p[k].item() == pytest.approx(ref_p.item(), rel=1e-5)


def test_log_pi_input_is_clipped_rescaled_and_detached() -> None:
    lp = torch.tensor([-30.0, -20.0, -5.0, 10.0, 15.0], requires_grad=True)
    out = rescale_log_pi(lp, -20.0, 10.0)
    assert out.tolist() == pytest.approx([0.0, 0.0, 0.5, 1.0, 1.0])  # (clip(x) + 20) / 30
    assert not out.requires_grad  # the discriminator does not train the policy through log π


def tiny_set(n_expert: int = 60, n_supp: int = 120, nan_action: bool = False) -> TrainingSet:
    """Expert actions a = tanh(s_0), supplementary ones uniform; the last 20 rows held out."""
    rng = np.random.default_rng(0)
    m = n_expert + n_supp
    obs = rng.normal(size=(m, 4)).astype(np.float32)
    action = rng.uniform(-1, 1, (m, 2)).astype(np.float32)
    action[:n_expert] = np.tanh(obs[:n_expert, :2])
    if nan_action:
        action[:n_expert] = np.nan
    tier = np.r_[np.zeros(n_expert), np.ones(n_supp)].astype(np.int8)
    episode = np.arange(m) // 20
    ends = np.r_[episode[1:] != episode[:-1], True]
    no_end = np.zeros(m, bool)
    data = OfflineData(
        obs, action, tier, episode, ["expert", "random"], "synthetic", obs, no_end, ends, "synthetic", "tiny"
    )
    holdout = np.zeros(m, bool)
    holdout[-20:] = True
    density = SimpleNamespace(holdout=holdout, obs_mean=obs.mean(0), obs_std=obs.std(0))
    return TrainingSet(data, density)  # type: ignore[arg-type]


def tiny_cfg(steps: int = 40) -> PolicyConfig:
    return dataclasses.replace(PolicyConfig(), steps=steps, log_every=10, hidden=[32, 32])


def test_fit_trains_every_seed_and_steps_the_discriminator_every_d_update_every(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    steps: list[list[int]] = []

    class CountingAdam(torch.optim.Adam):
        def __init__(self, *args: object, **kwargs: object) -> None:
            super().__init__(*args, **kwargs)  # type: ignore[arg-type]
            self.count = [0]
            steps.append(self.count)

        def step(self, closure=None):  # type: ignore[no-untyped-def, override]
            self.count[0] += 1
            return super().step(closure)

    monkeypatch.setattr(torch.optim, "Adam", CountingAdam)
    options = Settings(batch_size=16, d_update_every=10, disc_branch=8, disc_hidden=16)
    fitted = fit("dwbc", tiny_set(), tiny_cfg(25), seeds=[0, 1], options=options, desc="dwbc test")
    assert steps == [[25], [2]]  # the policy every step; the discriminator at steps 10 and 20 only
    assert fitted.rows == 160  # training rows of D_E and D_O, the 20 held out left out
    assert [row["step"] for row in fitted.log] == [10, 20, 25]
    last = fitted.log[-1]
    assert all(np.isfinite(v) for v in last.values())
    assert 0.1 <= last["d_expert"] <= 0.9 and 0 <= last["supp_weight_zero"] <= 1
    assert last["loss_min"] < last["loss_max"]  # two seeds, trained apart
    w = fitted.policy.net.weights[0].detach()
    assert not torch.equal(w[0], w[1])


def test_a_non_finite_loss_names_the_method_and_the_step() -> None:
    with pytest.raises(RailError, match=r"dwbc test: DWBC's loss became NaN/inf by step 10"):
        fit("dwbc", tiny_set(nan_action=True), tiny_cfg(), seeds=[0], options=Settings(), desc="dwbc test")


def test_dwbc_has_no_weighting_variants() -> None:
    with pytest.raises(RailError, match="'dwbc-multiply' is not a method"):
        fit("dwbc-multiply", tiny_set(), tiny_cfg(), seeds=[0], options=Settings(), desc="d")


def test_settings_come_from_params_methods_and_bad_ones_name_the_field() -> None:
    params = from_dict(Params, {"methods": {"dwbc": {"alpha": 7.5, "eta": 0.4}}}, source="params.yaml")
    assert method_settings("dwbc", params.methods) == Settings(alpha=7.5, eta=0.4)
    assert method_settings("dwbc", {}) == Settings()  # the reference's defaults
    assert dwbc.DISCRIMINATOR is None
    for bad, says in (({"alpah": 1.0}, "unknown field 'alpah'"), ({"eta": 1.5}, "field 'eta': must be in")):
        with pytest.raises(RailError, match=r"params.yaml: field 'methods.dwbc'") as err:
            from_dict(Params, {"methods": {"dwbc": bad}}, source="params.yaml")
        assert says in str(err.value)


@pytest.mark.agents
def test_dwbc_through_the_grid(agents_dir: Path, tmp_path: Path) -> None:
    from rail.grid.executor import LocalExecutor
    from rail.grid.run import run_grid
    from rail.grid.spec import paper_cells
    from rail.grid.store import ResultStore
    from tests.test_grid import tiny_paper, tiny_params

    params = tiny_params(agents_dir)  # 30 policy steps: d_update_every 10 so that the discriminator learns
    params = dataclasses.replace(params, methods={"dwbc": {"d_update_every": 10, "batch_size": 32}})
    paper = dataclasses.replace(
        tiny_paper(tmp_path / "results"),
        seeds=[0, 1],
        methods=["bc-expert", "dwbc"],
        coverage=dataclasses.replace(tiny_paper(tmp_path).coverage, sets={}),
        discriminator_sizes=dataclasses.replace(tiny_paper(tmp_path).discriminator_sizes, expert_episodes=[]),
        online=dataclasses.replace(tiny_paper(tmp_path).online, methods=[]),
    )
    run_grid(paper, params, LocalExecutor(), log=lambda _: None)
    store = ResultStore(Path(paper.results))
    cell = next(c for c in paper_cells(paper, params) if c.kind == "offline" and c.method == "dwbc")
    assert cell.settings["method"]["d_update_every"] == 10  # its own settings are in its key
    result = store.load(cell)
    assert result is not None and np.isfinite(result["final_nll"])
    for space in result["evaluation"].values():
        for sigma in space.values():
            assert len(sigma["scores"]) == 2 and np.isfinite(sigma["scores"]).all()  # 2 seeds
