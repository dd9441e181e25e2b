"""The online phase: κ and P_X on known distributions, the UTM counter, the learner, and a recorded run
(one MCAP message per env step, a verified .rrd, audit, replay, a SIGKILL that keeps whole episodes, and
byte-identical reruns)."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
import torch
from mcap.reader import make_reader
from mcap.records import Footer
from mcap.stream_reader import StreamReader

from rail.config import DensityConfig, DiscriminatorConfig, OnlineConfig, Params, PolicyConfig, from_dict
from rail.errors import RailError
from rail.models.density import GMMDensity, InclusionTable
from rail.models.nets import Discriminator, select_model
from rail.models.numpy_nets import NumpyDiscriminator, NumpyPolicy
from rail.online.run import run_episodes
from rail.online.shift import ShiftScorer, UpdateTimeManager
from rail.stages.audit import episode_table, run_audit
from rail.stages.density import run_density
from rail.stages.discriminator import run_discriminator
from rail.stages.online import Run, prepare, record_run, run_online
from rail.stages.online_report import run_online_report
from rail.stages.policy import run_policy
from rail.stages.replay import replay
from rail.telemetry.mcap_log import McapRunWriter, read_run
from tests.conftest import small_policy
from tests.test_offline_stages import write_tier

RERUN = Path(sys.executable).parent / "rerun"


def standard_gmm(d: int, k: int = 1, offset: float = 0.0) -> GMMDensity:
    means = np.zeros((k, d)) + offset
    means[:, 0] += np.arange(k) * 3.0
    return GMMDensity(np.log(np.full(k, 1.0 / k)), means, np.repeat(np.eye(d)[None], k, 0))


def scorer(
    combine: str = "mean", alpha: float = 0.5, k_supp: int = 1, mean: float = 0.0, std: float = 1.0
) -> ShiftScorer:
    rng = np.random.default_rng(0)
    d = 2
    e, s = standard_gmm(d), standard_gmm(d, k_supp, offset=0.5)
    tables = [
        InclusionTable(np.sort(g.log_density(rng.standard_normal((4000, d)) + off)), alpha)
        for g, off in ((e, 0.0), (s, 0.5))
    ]
    return ShiftScorer(
        gmm_expert=e,
        gmm_supp=s,
        table_expert=tables[0],
        table_supp=tables[1],
        obs_mean=np.full(d, mean),
        obs_std=np.full(d, std),
        combine=combine,  # type: ignore[arg-type]
    )


def test_inclusion_probability_on_a_standard_normal() -> None:
    """Under N(0, I): P = 1 at the mode, 0 far out; with α = 1 P is the CDF of log p, ≈ 0.5 at its median."""
    sc = scorer()
    assert sc.tables[0].probability(np.array([sc.gmms(np.zeros(2))[0]]))[0] == 1.0
    kappa, p_e, p_s = sc(np.array([12.0, -12.0]))
    assert p_e == 0.0 and p_s == 0.0 and kappa == 0.0
    plain = InclusionTable(sc.tables[0].sorted_log_density, 1.0)
    # a 2-d standard normal's log density has its median at radius² = 2 ln 2
    r = np.sqrt(2 * np.log(2))
    median = standard_gmm(2).log_density(np.array([[r, 0.0]]))
    assert abs(plain.probability(median)[0] - 0.5) < 0.03
    assert abs(sc.tables[0].probability(median)[0] - 1.0) < 0.06  # α = 0.5 doubles it, capped at 1


@pytest.mark.parametrize("k_supp", [1, 3])
def test_the_per_step_scorer_equals_the_batched_densities(k_supp: int) -> None:
    """Raw observations, z-scored with mean 3 and std 2 (folded into the scorer's factors)."""
    sc = scorer(k_supp=k_supp, mean=3.0, std=2.0)
    e, s = standard_gmm(2), standard_gmm(2, k_supp, offset=0.5)
    for x in 3.0 + np.random.default_rng(1).standard_normal((50, 2)) * 4:
        z = (x[None] - 3.0) / 2.0
        kappa, p_e, p_s = sc(x)
        assert sc.gmms(x) == pytest.approx([e.log_density(z)[0], s.log_density(z)[0]], rel=1e-12)
        want_e = sc.tables[0].probability(e.log_density(z))[0]
        want_s = sc.tables[1].probability(s.log_density(z))[0]
        assert p_e == pytest.approx(want_e) and p_s == pytest.approx(want_s)
        assert kappa == pytest.approx((want_e + want_s) / 2)
        assert scorer("max", k_supp=k_supp, mean=3.0, std=2.0)(x)[0] == pytest.approx(max(want_e, want_s))


def test_update_time_management_counts_consecutive_shifted_steps() -> None:
    utm = UpdateTimeManager(n_ds=3, threshold=0.4)
    kappas = [0.9, 0.1, 0.1, 0.9, 0.1, 0.1, 0.1, 0.1, 0.4]
    steps = [(*utm.step(k), utm.count) for k in kappas]
    assert steps == [  # (counted, shifted, update now, count): with detection, counted = shifted
        (False, False, False, 0),
        (True, True, False, 1),
        (True, True, False, 2),
        (False, False, False, 0),  # a familiar state breaks the run of shifted steps
        (True, True, False, 1),
        (True, True, False, 2),
        (True, True, True, 0),  # N_ds reached: update, count restarts
        (True, True, False, 1),
        (False, False, False, 0),  # κ = κ_TH is not shifted
    ]
    utm.step(0.0)
    utm.new_episode()
    assert utm.count == 0
    schedule = UpdateTimeManager(n_ds=2, threshold=0.4, detect=False)
    counted_unshifted = [(True, False, False), (True, False, True), (True, False, False)]
    assert [schedule.step(0.9) for _ in range(3)] == counted_unshifted  # every step counted, none shifted


def test_numpy_inference_matches_torch_and_select_model_picks_one_seed() -> None:
    torch.manual_seed(0)
    mean, std = np.arange(5.0), np.linspace(0.5, 2.0, 5)
    policy = small_policy(5, 2, 16, [3, 4, 5], obs_mean=mean, obs_std=std)
    one = select_model(policy, 1)
    obs = np.random.default_rng(0).standard_normal(5).astype(np.float32)
    mu, log_std = (t[0, 0].detach().numpy() for t in one(torch.as_tensor(obs)[None, None]))
    mu_stack = policy(torch.as_tensor(obs)[None, None].expand(3, 1, 5))[0][1, 0].detach().numpy()
    np.testing.assert_allclose(mu, mu_stack, rtol=1e-6)
    actor, unbounded, noise = NumpyPolicy(one), np.full(2, np.inf), np.array([1.0, -2.0])
    got_mu = actor.act(obs, np.zeros(2), -unbounded, unbounded)
    np.testing.assert_allclose(got_mu, mu, rtol=1e-4, atol=1e-5)
    sampled = actor.act(obs, noise, -unbounded, unbounded)
    np.testing.assert_allclose(sampled, mu + np.exp(log_std) * noise, rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(
        actor.act(obs, noise, -np.full(2, 0.1), np.full(2, 0.1)), np.clip(sampled, -0.1, 0.1)
    )
    points = np.stack([obs, obs + 1, obs - 2])  # a filter's posterior points: the mean of their μ
    want_mean = np.mean([actor.act(p, np.zeros(2), -unbounded, unbounded) for p in points], 0)
    np.testing.assert_allclose(actor.mean_act(points), want_mean, rtol=1e-6, atol=1e-7)
    disc = Discriminator(
        n_models=1, obs_dim=5, act_dim=2, hidden=[16, 16], seeds=[0], obs_mean=mean, obs_std=std, clip=0.01
    )
    o, a = (
        np.random.default_rng(1).standard_normal((2, 7, 5)).astype(np.float32)[0],
        np.ones((7, 2), np.float32),
    )
    want = disc(torch.as_tensor(o)[None], torch.as_tensor(a)[None])[0].detach().numpy()
    np.testing.assert_allclose(NumpyDiscriminator(disc)(o, a), want, rtol=1e-4, atol=1e-6)


def tiny_online(**overrides: object) -> Params:
    online = OnlineConfig(
        episodes=2, seeds=[0], n_ds=3, disc_steps=2, policy_steps=2, pool_size=64, buffer_size=500
    )
    return Params(
        seeds=[0, 1],
        density=DensityConfig(helper_steps=20, components=[1]),
        discriminator=DiscriminatorConfig(methods=["rail"], steps=20, lambda_warm_steps=10, log_every=10),
        policy=PolicyConfig(steps=10, methods=["rail"]),
        online=dataclasses.replace(online, **overrides),  # type: ignore[arg-type]
    )


@pytest.fixture(scope="module")
def offline_repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A working directory with tiny demos and the offline rail models trained on them."""
    root = tmp_path_factory.mktemp("online")
    folder = root / "data" / "demos" / "Hopper-v5"
    write_tier(folder, "expert", 0, 10)
    write_tier(folder, "random", 1, 20)
    cwd = os.getcwd()
    os.chdir(root)
    params = tiny_online()
    run_density(params, "Hopper-v5")
    run_discriminator(params, "Hopper-v5", "rail")
    run_policy(params, "Hopper-v5", "rail")
    os.chdir(cwd)
    return root


@pytest.fixture
def in_repo(offline_repo: Path) -> Path:
    cwd = os.getcwd()
    os.chdir(offline_repo)
    yield offline_repo
    os.chdir(cwd)


def verify_rrd(path: Path) -> None:
    done = subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr


def test_a_recorded_run_logs_every_step_and_audits_and_replays(
    in_repo: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    params = tiny_online(episodes=3)
    line = run_online(params, "Hopper-v5", "rail", 0.1, 0)
    assert line.startswith("online Hopper-v5 rail σ=0.1 seed 0: 3 episodes")
    result = json.loads((in_repo / "data/online/Hopper-v5/rail/sigma-0.1/seed-0.json").read_text())
    log = read_run(in_repo / "logs/online/Hopper-v5/rail/sigma-0.1/seed-0.mcap")
    steps = sum(e["steps"] for e in result["episodes"])
    assert log.complete and log.steps.height == steps == result["summary"]["steps"]
    assert log.steps["global_step"].to_list() == list(range(steps))  # one message per env step, in order
    assert log.episodes["return"].to_list() == pytest.approx([e["return"] for e in result["episodes"]])
    assert log.updates.height == result["summary"]["updates"] > 0
    assert log.metadata["upstream"]["demos_fingerprint"] and log.run["method"] == "rail"
    # rail updates only after N_ds consecutive shifted steps, each seen in the step channel
    for u in log.updates.iter_rows(named=True):
        window = log.steps.filter(
            (log.steps["global_step"] > u["global_step"] - 3) & (log.steps["global_step"] <= u["global_step"])
        )
        assert window["shifted"].all()
    rrd = in_repo / "logs/online/Hopper-v5/rail/sigma-0.1/seed-0.rrd"
    verify_rrd(rrd)
    steps_obs = np.array(log.steps["obs"].to_list())
    np.testing.assert_array_equal(steps_obs, np.array(log.steps["observed"].to_list()))  # no filter
    summary = run_audit(log.path, in_repo / "audit")
    out = capsys.readouterr().out
    assert "return_before" in out and f"{steps} steps" in summary
    episodes = pl.read_csv(in_repo / "audit" / "seed-0.episodes.csv")
    assert episodes.height == 3 and "model_loss_before" not in out  # rail has no model of its own
    assert (episodes["observed_rmse"] == episodes["input_rmse"]).all() and (episodes["input_rmse"] > 0).all()
    assert replay(log.path, in_repo / "replay.rrd") == 3
    verify_rrd(in_repo / "replay.rrd")
    # MCAP is the source of truth: the replay holds the same data as the live recording
    same = subprocess.run(
        [str(RERUN), "rrd", "compare", str(rrd), str(in_repo / "replay.rrd")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert same.returncode == 0, same.stderr[-2000:]


def test_every_method_starts_from_the_same_policy_and_only_frozen_never_updates(in_repo: Path) -> None:
    params = tiny_online(episodes=1)
    summaries = {}
    for method in ("frozen", "frozen-mean", "frozen-tempered", "bc-online", "rail-noutm"):
        run_online(params, "Hopper-v5", method, 0.1, 0)
        summaries[method] = json.loads(
            (in_repo / f"data/online/Hopper-v5/{method}/sigma-0.1/seed-0.json").read_text()
        )
    assert summaries["frozen"]["summary"]["updates"] == summaries["frozen-mean"]["summary"]["updates"] == 0
    steps = summaries["rail-noutm"]["summary"]["steps"]
    assert summaries["rail-noutm"]["summary"]["updates"] == steps // 3  # every N_ds = 3 steps, no detection
    logs = {m: read_run(in_repo / f"logs/online/Hopper-v5/{m}/sigma-0.1/seed-0.mcap") for m in summaries}
    first = {m: log.steps["action"][0].to_list() for m, log in logs.items()}
    assert first["frozen"] == first["bc-online"] == first["rail-noutm"]  # same policy, same first draw
    assert first["frozen-mean"] != first["frozen"]  # μ(s), not a draw ...
    assert (
        logs["frozen-mean"].steps["obs"][0].to_list() == logs["frozen"].steps["obs"][0].to_list()
    )  # ... at s_0
    mean, sampled, tempered = (np.array(first[m]) for m in ("frozen-mean", "frozen", "frozen-tempered"))
    inside = np.abs(sampled) < 1  # not clipped to Hopper's action box
    assert inside.any() and not np.allclose(tempered, mean)  # the same draw ε, at a quarter of σ(s)
    assert np.allclose(
        tempered[inside], (mean + params.online.temperature * (sampled - mean))[inside], atol=1e-5
    )


def test_tempered_actions_have_their_own_baseline_and_only_their_cells_carry_the_temperature() -> None:
    from rail.config import Params
    from rail.grid.spec import data_spec, online_cell
    from rail.methods.online import act_of, action_scale, frozen_baseline

    names = ["rail", "rail-tempered", "frozen", "frozen-mean", "frozen-tempered"]
    assert [frozen_baseline(m, names) for m in names] == [
        "frozen",
        "frozen-tempered",
        None,
        "frozen",
        "frozen",
    ]
    assert [action_scale(act_of(m, "sample"), 0.25) for m in names] == [1.0, 0.25, 1.0, 0.0, 0.25]
    params = Params()
    hotter = dataclasses.replace(params, online=dataclasses.replace(params.online, temperature=0.5))
    data = data_spec(params, "Hopper-v5")

    def key(method: str, p: Params) -> str:
        return online_cell(p, data, method, 0.1, "raw", (0,)).key

    assert key("frozen", hotter) == key("frozen", params)  # τ is no part of a sampling cell
    assert key("frozen-tempered", hotter) != key("frozen-tempered", params)
    with pytest.raises(RailError, match=r"params.yaml: field 'online.temperature': must be in \(0, 1\]"):
        from_dict(OnlineConfig, {"temperature": 0.0}, source="params.yaml", prefix="online.")


class _Shift:
    """An estimator whose estimate is the observation + 1; it keeps what it was given."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def start(self) -> _Shift:
        return self

    def reset(self, obs: np.ndarray) -> np.ndarray:
        self.seen.append(obs[0, 0].copy())
        return obs + 1

    def step(self, action: np.ndarray, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        self.actions.append(action[0, 0].copy())
        return self.reset(obs)


class _Keep:
    """A learner that keeps every step and never updates."""

    def __init__(self) -> None:
        self.steps: list[Any] = []

    def observe(self, step: Any) -> bool:
        self.steps.append(step)
        return False


def test_with_an_estimator_the_policy_and_the_learner_see_its_estimates(in_repo: Path) -> None:
    """And the recording keeps both: the noisy observation and the estimate the policy saw, whose errors
    against the true state the audit reports per episode."""
    run = Run("Hopper-v5", "frozen", 0.1, 0, 0.5, 1)
    spec, metadata = prepare(tiny_online(episodes=1), run)
    estimator, learner = _Shift(), _Keep()
    spec = dataclasses.replace(spec, estimator=estimator, learner=learner)
    mcap = in_repo / "shift.mcap"
    record_run(spec, run, metadata, mcap, in_repo / "shift.rrd")
    log = read_run(mcap)
    observed, seen = (np.array(log.steps[k].to_list()) for k in ("observed", "obs"))
    np.testing.assert_array_equal(observed, np.array(estimator.seen[:-1]))
    np.testing.assert_allclose(seen - observed, 1.0)
    truth = np.array(log.steps["true_obs"].to_list())
    audit = episode_table(log)
    assert audit["input_rmse"][0] == pytest.approx(np.sqrt(((seen - truth) ** 2).mean()))
    assert audit["observed_rmse"][0] == pytest.approx(np.sqrt(((observed - truth) ** 2).mean()))
    steps = learner.steps
    assert len(estimator.seen) == len(steps) + 1  # the first observation, then one per step
    for k, step in enumerate(steps):
        np.testing.assert_array_equal(step.obs, estimator.seen[k] + 1)
        np.testing.assert_array_equal(step.next_obs, estimator.seen[k + 1] + 1)
        np.testing.assert_array_equal(step.action, estimator.actions[k])  # the filter hears each action


class _Pair(_Shift):
    """An estimator that hands the policy two points, the observation + 1 and + 3: their mean is + 2."""

    def reset(self, obs: np.ndarray) -> np.ndarray:
        self.seen.append(obs[0, 0].copy())
        return np.stack([obs + 1, obs + 3], -2)


def test_on_posterior_points_the_policy_takes_their_mean_action_and_the_rest_sees_their_mean(
    in_repo: Path,
) -> None:
    spec, _ = prepare(tiny_online(episodes=1), Run("Hopper-v5", "frozen-mean", 0.1, 0, 0.5, 1))
    estimator, learner = _Pair(), _Keep()
    run_episodes(dataclasses.replace(spec, estimator=estimator, learner=learner), None, "pair")
    actor, space = NumpyPolicy(spec.policy), spec.env.action_space
    assert len(learner.steps) == len(estimator.actions) > 0
    for k, step in enumerate(learner.steps):
        seen = estimator.seen[k][None, None]
        np.testing.assert_allclose(step.obs, estimator.seen[k] + 2, rtol=1e-15)
        mean_action = (actor(seen + 1) + actor(seen + 3))[0, 0] / 2
        np.testing.assert_allclose(step.action, np.clip(mean_action, space.low, space.high), atol=1e-5)
        np.testing.assert_array_equal(step.action, estimator.actions[k])


KILLED_RUN = """
import os
from rail.stages.online import run_online
from rail.telemetry.recorder import RunTelemetry
from tests.test_online import tiny_online

step = RunTelemetry.step


def dying(self, record, time_ns):
    if record["episode"] == 2 and record["step"] == 3:
        os.kill(os.getpid(), 9)
    step(self, record, time_ns)


RunTelemetry.step = dying
run_online(tiny_online(episodes=4), "Hopper-v5", "rail", 0.3, 0)
"""


def test_a_run_killed_mid_episode_keeps_every_finished_episode_for_any_mcap_reader(
    in_repo: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SIGKILL inside episode 2: the partial MCAP reads to episode 1 with the mcap package's own readers,
    a folder audit lists it apart from the comparison, and the next run of the stage deletes it."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    done = subprocess.run(
        [sys.executable, "-c", KILLED_RUN], cwd=in_repo, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == -9, done.stderr[-2000:]
    folder = in_repo / "logs/online/Hopper-v5/rail/sigma-0.3"
    partial = folder / "seed-0.partial.mcap"
    assert partial.is_file() and (folder / "seed-0.partial.rrd").is_file()
    assert not (folder / "seed-0.mcap").exists()
    with partial.open("rb") as fh:
        topics = [c.topic for _, c, _ in make_reader(fh).iter_messages()]
        fh.seek(0)
        assert isinstance(list(StreamReader(fh).records)[-1], Footer)
    log = read_run(partial)
    assert not log.complete and log.episodes["episode"].to_list() == [0, 1]
    assert topics.count("/rail/episode") == 2 and topics.count("/rail/step") == log.steps.height
    run_online(tiny_online(episodes=1), "Hopper-v5", "frozen", 0.3, 0)
    line = run_audit(in_repo / "logs/online/Hopper-v5", in_repo / "crash-audit")
    assert "1 partial runs left out" in line and "partial runs (stopped early)" in capsys.readouterr().out
    assert str(partial) in (in_repo / "crash-audit/partial.csv").read_text()
    runs = (in_repo / "crash-audit/runs.csv").read_text()
    assert "partial" not in runs and "sigma-0.3/seed-0.mcap" in runs
    run_online(tiny_online(episodes=1), "Hopper-v5", "rail", 0.3, 0)
    assert sorted(p.name for p in folder.iterdir()) == ["seed-0.mcap", "seed-0.rrd"]


def test_identical_runs_write_identical_files_and_wall_times_go_to_logs_timing(
    in_repo: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1767225600")
    params = tiny_online(episodes=2, methods=["rail", "frozen"], sigmas=[0.5])
    versioned = [
        "logs/online/Hopper-v5/rail/sigma-0.5/seed-0.mcap",
        "data/online/Hopper-v5/rail/sigma-0.5/seed-0.json",
        "data/online/Hopper-v5/frozen/sigma-0.5/seed-0.json",
        "metrics/online.json",
        "reports/online.md",
    ]
    outputs, rrds = [], []
    for k in range(2):
        for method in params.online.methods:
            run_online(params, "Hopper-v5", method, 0.5, 0)
        report = run_online_report(params)
        outputs.append({name: (in_repo / name).read_bytes() for name in versioned})
        rrds.append(in_repo / f"run-{k}.rrd")
        shutil.copy(in_repo / "logs/online/Hopper-v5/rail/sigma-0.5/seed-0.rrd", rrds[-1])
    assert outputs[0] == outputs[1]
    # rerun gives every chunk a fresh id: the bytes differ, the data (in order) does not
    same = subprocess.run(
        [str(RERUN), "rrd", "compare", *map(str, rrds)], capture_output=True, text=True, timeout=120
    )
    assert same.returncode == 0, same.stderr[-2000:]
    timing = json.loads((in_repo / "logs/timing/online/Hopper-v5/rail/sigma-0.5/seed-0.json").read_text())
    result = json.loads(outputs[0]["data/online/Hopper-v5/rail/sigma-0.5/seed-0.json"])
    assert len(timing["updates"]) == result["summary"]["updates"] > 0
    assert result["summary"]["gradient_steps"] == result["summary"]["updates"] * (2 + 2)
    assert "seconds" not in json.dumps(result) and "update wall time per run" in report
    metrics = json.loads(outputs[0]["metrics/online.json"])["Hopper-v5"]
    assert set(metrics) == {"rail", "frozen"} and set(metrics["rail"]) == {"sigma=0.5"}  # env.method.sigma
    with (in_repo / versioned[0]).open("rb") as fh:
        first = next(m for _, _, m in make_reader(fh).iter_messages())
    assert first.log_time == 1_767_225_600 * 10**9  # the run's start + sim time 0


def test_replay_and_audit_refuse_an_unreadable_file_and_a_run_with_no_finished_episode(
    in_repo: Path, tmp_path: Path
) -> None:
    from rail.cli import main
    from rail.errors import RailError

    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file at all")
    with pytest.raises(RailError, match=r"garbage\.mcap"):
        replay(garbage, tmp_path / "garbage.rrd")
    _, metadata = prepare(tiny_online(), Run("Hopper-v5", "frozen", 0.1, 0, 0.4, 1))
    empty = tmp_path / "seed-0.partial.mcap"
    with empty.open("wb") as fh:  # killed before its first episode ended
        McapRunWriter(fh, metadata, obs_dim=11, act_dim=3, nq=6, start_ns=0)
    with pytest.raises(RailError, match="no finished episode"):
        replay(empty, tmp_path / "empty.rrd")
    assert episode_table(read_run(empty)).is_empty()
    with pytest.raises(RailError, match=r"no finished episode.*nothing to audit"):
        run_audit(empty, tmp_path / "audit")
    old = tmp_path / "old.mcap"
    with old.open("wb") as fh:  # an older rail's steps: no noisy observation beside what the policy saw
        writer = McapRunWriter(fh, metadata, obs_dim=11, act_dim=3, nq=6, start_ns=0)
        writer.write("/rail/step", {"episode": 0, "step": 0, "global_step": 0, "obs": [0.0] * 11}, 0)
        writer.end_episode({"episode": 0, "global_step": 0}, 0)
        writer.close()
    with pytest.raises(RailError, match=r"old\.mcap: its steps lack .*observed.*older rail"):
        replay(old, tmp_path / "old.rrd")
    assert main(["replay", str(empty), "--no-viewer", "--out", str(tmp_path / "empty.rrd")]) == 2
    assert main(["audit", str(empty), "--out", str(tmp_path / "audit")]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["garbage.mcap", "old.mcap", "seed-0.partial.mcap"]


def test_the_online_stage_refuses_an_unknown_seed_a_foreign_discriminator_and_a_missing_policy(
    in_repo: Path, tmp_path: Path
) -> None:
    from rail.errors import RailError
    from rail.models.nets import read_model, write_payload

    with pytest.raises(RailError, match="seed 7"):
        run_online(tiny_online(), "Hopper-v5", "rail", 0.1, 7)
    shutil.copytree(in_repo / "data", tmp_path / "foreign" / "data")
    disc = tmp_path / "foreign" / "data" / "discriminator" / "Hopper-v5" / "rail" / "model.pt"
    payload = read_model(disc)
    write_payload(disc, {**payload, "extra": {**payload["extra"], "fingerprint": "another env's demos"}})
    os.chdir(tmp_path / "foreign")
    with pytest.raises(
        RailError, match=r"discriminator/Hopper-v5/rail/model.pt: trained on other demonstrations"
    ):
        run_online(tiny_online(), "Hopper-v5", "rail", 0.1, 0)
    shutil.copytree(in_repo / "data" / "demos", tmp_path / "data" / "demos")
    shutil.copytree(in_repo / "data" / "density", tmp_path / "data" / "density")
    os.chdir(tmp_path)
    with pytest.raises(RailError, match="run `dvc repro`"):
        run_online(tiny_online(), "Hopper-v5", "rail", 0.1, 0)


def test_audit_of_a_folder_compares_runs_by_method_and_sigma(in_repo: Path) -> None:
    params = tiny_online(episodes=1)
    for method in ("rail", "frozen"):
        run_online(params, "Hopper-v5", method, 0.2, 0)
    line = run_audit(in_repo / "logs" / "online", in_repo / "compare")
    assert "runs compared by method and σ" in line
    table = (in_repo / "compare" / "comparison.csv").read_text().splitlines()
    assert table[0].startswith("env,sigma,method,runs")
    assert any(",0.2,frozen,1," in row for row in table) and any(",0.2,rail,1," in row for row in table)
