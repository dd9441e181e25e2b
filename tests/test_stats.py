"""rail.stats against hand-computed values, a by-hand numpy bootstrap and rliable itself."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics

from rail import stats
from rail.stats import Interval


def test_interval_text_and_excludes():
    ci = Interval(12.345, 10.0, 14.96)
    assert str(ci) == "12.3 [10.0, 15.0]"
    assert ci.text(2) == "12.35 [10.00, 14.96]"
    assert ci.excludes(9.9) and ci.excludes(15.0)
    assert not ci.excludes(10.0) and not ci.excludes(12.0) and not ci.excludes(14.96)
    assert -ci == Interval(-12.345, -14.96, -10.0)


def test_mean_ci_equals_a_bootstrap_by_hand():
    x = np.array([1.0, 2.0, 4.0, 8.0])
    ci = stats.mean_ci(x, resamples=7, seed=3)
    # by hand: 7 resamples of the 4 seeds, all indices drawn at once; percentile interval at 2.5 and 97.5
    idx = np.random.default_rng(3).integers(0, 4, size=(7, 4, 1))[..., 0]
    means = x[idx].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    assert ci.mean == 3.75  # (1 + 2 + 4 + 8) / 4
    assert ci.low == pytest.approx(low, abs=1e-12) and ci.high == pytest.approx(high, abs=1e-12)
    # linear interpolation between the two smallest and the two largest of the 7 sorted means
    m = np.sort(means)
    assert ci.low == pytest.approx(m[0] + 0.15 * (m[1] - m[0]), abs=1e-12)  # rank 0.025 · 6 = 0.15
    assert ci.high == pytest.approx(m[5] + 0.85 * (m[6] - m[5]), abs=1e-12)  # rank 0.975 · 6 = 5.85


def test_mean_ci_contains_the_mean_and_is_seeded():
    x = np.random.default_rng(0).normal(100.0, 15.0, size=10)
    ci = stats.mean_ci(x)
    assert ci.mean == pytest.approx(x.mean(), abs=1e-12)
    assert ci.low < ci.mean < ci.high
    # a 95% CI of the mean of 10 normal draws: about ±1.96 s/√10 (a bootstrap is somewhat narrower)
    normal = 1.96 * x.std(ddof=1) / np.sqrt(10)
    assert 0.5 * normal < (ci.high - ci.low) / 2 < normal
    assert stats.mean_ci(x) == ci and stats.mean_ci(x, seed=0) == ci
    assert stats.mean_ci(x, seed=1) != ci
    assert stats.mean_ci(x, confidence=0.5).high - stats.mean_ci(x, confidence=0.5).low < ci.high - ci.low


def test_constant_sample_and_one_seed_give_a_point():
    assert stats.mean_ci(np.full(6, 3.0)) == Interval(3.0, 3.0, 3.0)
    assert stats.mean_ci(np.array([7.5])) == Interval(7.5, 7.5, 7.5)
    assert stats.paired_difference(np.array([5.0]), np.array([2.0])) == Interval(3.0, 3.0, 3.0)
    assert stats.iqm_ci(np.full((5, 2), -1.0)) == Interval(-1.0, -1.0, -1.0)
    assert stats.probability_of_improvement_ci(np.ones((4, 2)), np.zeros((3, 2))) == Interval(1.0, 1.0, 1.0)


def test_iqm_by_hand():
    scores = np.array([[1.0, 8.0], [2.0, 7.0], [3.0, 100.0], [-50.0, 4.0]])
    # all 8 values sorted: -50, 1, 2, 3, 4, 7, 8, 100; a quarter (2) cut at each end leaves 2, 3, 4, 7
    # IQM = (2 + 3 + 4 + 7) / 4 = 16 / 4 = 4
    assert stats.iqm(scores) == 4.0
    ci = stats.iqm_ci(scores)
    assert ci.mean == 4.0 and ci.low <= 4.0 <= ci.high


def test_probability_of_improvement_by_hand():
    # one task, x = [1, 2], y = [0, 2]: pairs 1>0: 1, 1<2: 0, 2>0: 1, 2=2: ½ -> (1 + 0 + 1 + 0.5) / 4 = 0.625
    assert stats.probability_of_improvement(np.array([[1.0], [2.0]]), np.array([[0.0], [2.0]])) == 0.625
    # a second task where x = [0, 0] loses every pair to y = [1, 1]: (0.625 + 0) / 2 = 0.3125
    x, y = np.array([[1.0, 0.0], [2.0, 0.0]]), np.array([[0.0, 1.0], [2.0, 1.0]])
    assert stats.probability_of_improvement(x, y) == 0.3125
    assert stats.probability_of_improvement(y, x) == 1 - 0.3125
    # 3 runs against 2: x = [1, 2, 3], y = [0, 2]: 1 + 0 + 1 + ½ + 1 + 1 = 4.5 of 6 pairs = 0.75
    assert stats.probability_of_improvement(np.array([[1.0], [2.0], [3.0]]), np.array([[0.0], [2.0]])) == 0.75
    # a method against itself: ½
    assert stats.probability_of_improvement(x, x) == 0.5
    ci = stats.probability_of_improvement_ci(x, y)
    assert ci.mean == 0.3125 and 0.0 <= ci.low <= ci.mean <= ci.high <= 1.0


@pytest.mark.parametrize("ties", [False, True])
def test_vectorised_statistics_equal_rliable(ties):
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(10, 4)), rng.normal(0.3, 1.0, size=(7, 4))
    if ties:  # integer scores: many ties within and across methods
        x, y = np.round(2 * x), np.round(2 * y)
    assert stats.iqm(x) == metrics.aggregate_iqm(x)
    assert stats._iqm_batch(x[None])[0] == pytest.approx(metrics.aggregate_iqm(x), abs=1e-12)
    assert stats.probability_of_improvement(x, y) == metrics.probability_of_improvement(x, y)
    assert stats._improvement_batch(x[None], y[None])[0] == pytest.approx(
        metrics.probability_of_improvement(x, y), abs=1e-12
    )


def test_stratified_intervals_equal_rliable_given_its_resamples():
    """rliable draws each replicate's indices with np.random.choice (global state): fed the same indices, the
    vectorised bootstrap gives rliable's percentile intervals."""
    rng = np.random.default_rng(1)
    x, y, reps = rng.normal(size=(5, 3)), rng.normal(size=(4, 3)), 200

    np.random.seed(7)
    _, ci = rly.get_interval_estimates({"x": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps)
    np.random.seed(7)
    idx = np.stack([np.random.choice(5, (5, 3)) for _ in range(reps)])
    ours = stats._percentile(stats.iqm(x), stats._iqm_batch(stats._resample(x, idx)), 0.95)
    np.testing.assert_allclose([ours.low, ours.high], ci["x"].ravel(), rtol=0, atol=1e-12)

    np.random.seed(7)
    _, ci = rly.get_interval_estimates(
        {"xy": (x, y)}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=reps
    )
    np.random.seed(7)
    draws = [(np.random.choice(5, (5, 3)), np.random.choice(4, (4, 3))) for _ in range(reps)]
    xr = stats._resample(x, np.stack([d[0] for d in draws]))
    yr = stats._resample(y, np.stack([d[1] for d in draws]))
    ours = stats._percentile(stats.probability_of_improvement(x, y), stats._improvement_batch(xr, yr), 0.95)
    np.testing.assert_allclose([ours.low, ours.high], ci["xy"].ravel(), rtol=0, atol=1e-12)


def test_iqm_ci_resamples_within_each_task():
    # task 0 always scores 0..4, task 1 always 100: a stratified replicate keeps 5 runs of each task, so
    # every replicate's IQM mixes both tasks (an unstratified one could drop a task entirely)
    scores = np.column_stack([np.arange(5.0), np.full(5, 100.0)])
    replicates = stats._iqm_batch(
        stats._resample(scores, stats._indices(np.random.default_rng(0), (5, 2), 500))
    )
    assert ((replicates > 0) & (replicates < 100)).all()
    ci = stats.iqm_ci(scores)
    assert ci.mean == stats.iqm(scores) and ci.low < ci.mean < ci.high


def test_paired_difference_by_hand_and_narrower_than_unpaired():
    a = np.array([10.0, 20.0, 30.0, 40.0])
    b = np.array([9.0, 18.0, 29.0, 37.0])
    d = stats.paired_difference(a, b)
    assert d.mean == 1.75  # differences 1, 2, 1, 3: 7 / 4
    assert d == stats.mean_ci(np.array([1.0, 2.0, 1.0, 3.0]))
    assert 1.0 <= d.low < d.mean < d.high <= 3.0
    # unpaired: a and b resampled independently; the seed effect (10 .. 40) swamps the difference
    rng = np.random.default_rng(0)
    diffs = a[rng.integers(0, 4, (10_000, 4))].mean(axis=1) - b[rng.integers(0, 4, (10_000, 4))].mean(axis=1)
    low, high = np.percentile(diffs, [2.5, 97.5])
    assert low < 0 < high and (d.high - d.low) < (high - low) / 5
    with pytest.raises(ValueError, match="same seeds"):
        stats.paired_difference(a, b[:3])


def test_best_cells_without_paired_data():
    clear = {"a": Interval(10, 9, 11), "b": Interval(5, 4, 6), "c": Interval(1, 0, 2)}
    assert stats.best_cells(clear) == {"a"}
    assert stats.best_cells({"a": Interval(10, 7, 13), "b": Interval(8, 6, 10.5)}) == set()
    # the runner-up is clearly behind, but a third method's wide CI reaches above the top's
    assert stats.best_cells({**clear, "c": Interval(3, -20, 30)}) == set()
    assert stats.best_cells({"a": Interval(10, 9, 11), "b": Interval(10, 9.5, 10.5)}) == set()  # a tie
    assert stats.best_cells({"only": Interval(1, 0, 2)}) == {"only"}
    assert stats.best_cells({}) == set()


def test_best_cells_with_paired_differences():
    overlapping = {"a": Interval(10, 7, 13), "b": Interval(8, 6, 10.5), "c": Interval(2, 1, 3)}
    clear = {("a", "b"): Interval(2, 1, 3), ("c", "a"): Interval(-8, -9, -7)}  # either order
    assert stats.best_cells(overlapping, clear) == {"a"}
    assert stats.best_cells(overlapping, {**clear, ("a", "b"): Interval(2, -0.5, 4.5)}) == set()
    with pytest.raises(ValueError, match="'a' and 'c'"):
        stats.best_cells(overlapping, {("a", "b"): Interval(2, 1, 3)})


def test_best_cells_from_correlated_seeds():
    # every seed shifts both methods alike: the CIs over seeds overlap, the seed-paired difference does not
    rng = np.random.default_rng(2)
    seed_effect = rng.normal(0.0, 20.0, size=10)
    scores = {
        "rail": 50 + seed_effect + rng.normal(0, 1, 10),
        "bc-expert": 45 + seed_effect + rng.normal(0, 1, 10),
    }
    intervals = {m: stats.mean_ci(s) for m, s in scores.items()}
    assert stats.best_cells(intervals) == set()
    paired = {("rail", "bc-expert"): stats.paired_difference(scores["rail"], scores["bc-expert"])}
    assert paired["rail", "bc-expert"].low > 0
    assert stats.best_cells(intervals, paired) == {"rail"}


def test_bootstraps_are_vectorised():
    x, scores = np.random.default_rng(0).normal(size=10), np.random.default_rng(0).normal(size=(10, 3))
    stats.mean_ci(x)
    start = time.perf_counter()
    stats.mean_ci(x)
    stats.iqm_ci(scores)
    # about 2 ms and 12 ms; a Python loop over the 10,000 replicates (as rliable's) takes about a second
    assert time.perf_counter() - start < 0.5


def test_bad_input():
    with pytest.raises(ValueError, match="1-D"):
        stats.mean_ci(np.ones((3, 2)))
    with pytest.raises(ValueError, match="non-empty"):
        stats.mean_ci(np.array([]))
    with pytest.raises(ValueError, match="NaN"):
        stats.iqm(np.array([[1.0, np.nan]]))
    with pytest.raises(ValueError, match="confidence"):
        stats.mean_ci(np.arange(3.0), confidence=95)
    with pytest.raises(ValueError, match="resamples"):
        stats.mean_ci(np.arange(3.0), resamples=0)
    with pytest.raises(ValueError, match="same tasks"):
        stats.probability_of_improvement(np.ones((3, 2)), np.ones((3, 3)))


def test_seeds_to_resolve_a_paired_difference_by_hand() -> None:
    # mean 0.4, sd 1.3416: n = (1.96 · 1.3416 / 0.4)² = 43.2 -> 44 seeds
    assert stats.seeds_to_resolve(np.array([1.0, -1.0, 1.0, -1.0, 2.0])) == 44
    assert stats.seeds_to_resolve(np.array([1.0, 2.0, 3.0])) == 2  # already resolved: at least 2
    assert stats.seeds_to_resolve(np.array([1.0, -1.0])) is None


def test_the_pairwise_line_says_which_differences_are_real() -> None:
    from rail.grid.report import pairwise_line

    score = {"a": {0: 10.0, 1: 12.0, 2: 11.0}, "b": {0: 1.0, 1: 2.0, 2: 1.5}, "c": {0: 1.0, 1: 3.0, 2: 0.0}}
    line = pairwise_line("Hopper-v5, σ = 0.1", score)
    # b − c = [0, −1, 1.5]: mean 0.167, sd 1.258 -> (1.96 · 1.258 / 0.167)² = 219 seeds
    assert line == (
        "- Hopper-v5, σ = 0.1: real: a > b (9.5), a > c (9.7); within noise (seeds that would resolve it at "
        "this spread): b vs c (≈ 219 seeds)"
    )


def test_the_coverage_gain_row_pairs_the_last_set_with_the_first_by_seed() -> None:
    from rail.grid.report import coverage_gain_row

    by_set = {
        "ME": {"Hopper-v5": {0: 10.0, 1: 12.0, 2: 11.0}, "Ant-v5": {}},
        "ME+M": {"Hopper-v5": {0: 0.0, 1: 0.0, 2: 0.0}, "Ant-v5": {}},
        "ME+M+R": {"Hopper-v5": {0: 5.0, 1: 6.0, 2: 4.0}, "Ant-v5": {0: 1.0}},
    }
    label, hopper, ant = coverage_gain_row(by_set, ["Hopper-v5", "Ant-v5"])
    assert label == "ME+M+R − ME"
    assert hopper.startswith("-6.0 [") and hopper.endswith("]*")  # −5, −6, −7: every seed lower
    assert ant == "—"  # one set without the env's cells


def test_the_verdict_line_ranks_rail_against_the_methods_deploying_its_policy_frozen_first() -> None:
    from rail.grid.report import verdict_line

    rail = {0: 10.0, 1: 12.0, 2: 11.0}
    score = {
        "rail": rail,
        "bc-online": {s: v + 1.0 for s, v in rail.items()},  # rail − bc-online = −1 on every seed
        "frozen": {s: v - 2.0 for s, v in rail.items()},  # +2 on every seed
        "gail": {0: 9.0, 1: 13.0, 2: 11.0},  # +1, −1, 0: no difference
        "ccil-kalman-frozen": {0: 90.0, 1: 91.0, 2: 92.0},  # deploys another policy: not compared
    }
    line = verdict_line("Hopper-v5, σ = 0.1", score)
    assert line is not None and line.startswith(
        "- Hopper-v5, σ = 0.1: rail beats frozen +2.0 [+2.0, +2.0]; below bc-online -1.0 [-1.0, -1.0]; "
        "within noise of gail +0.0 ["
    )
    assert "ccil-kalman" not in line
    assert verdict_line("Hopper-v5, σ = 0.1", {"rail": rail}) is None


def testonline_figures_are_one_per_deployed_policy(tmp_path: Path) -> None:
    from rail.grid.report import online_figures

    scores = np.arange(6.0).reshape(2, 3)  # (seeds, episodes)
    curves = {("Hopper-v5", 0.1): {"rail": scores, "frozen": scores, "ccil-kalman-frozen": scores + 50}}
    paths = online_figures(curves, ["Hopper-v5"], [0.1], tmp_path / "online-raw.png")
    assert [p.name for p in paths] == ["online-raw.png", "online-raw-ccil-kalman.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_the_aggregates_cover_every_env_and_then_every_method() -> None:
    from rail.grid.report import aggregate_section

    seeds = {0: 1.0, 1: 2.0, 2: 3.0}
    by_env = {
        "Hopper-v5": {"bc": {0.1: seeds}, "rail": {0.1: seeds}, "new": {0.1: seeds}},
        "Ant-v5": {"bc": {0.1: seeds}, "rail": {0.1: {s: v + 1 for s, v in seeds.items()}}, "new": {}},
    }
    metrics: dict = {}
    text = aggregate_section(["bc", "rail", "new"], "bc", by_env, metrics)
    first, second = text.split("\nAcross ")[1:]
    assert first.startswith("2 env(s) (Hopper-v5, Ant-v5; without new, not on every env)")
    assert "| σ | bc | rail |\n" in first
    assert second.startswith("1 env(s) (Hopper-v5), IQM") and "| σ | bc | rail | new |\n" in second
    # over all pairs of seeds: Hopper's equal samples give 0.5; on Ant {2, 3, 4} vs {1, 2, 3}: 6 of 9 pairs
    # above and 2 ties, 7/9
    both = metrics["aggregate"]["Hopper-v5, Ant-v5"]["rail"]["sigma=0.1"]
    assert both["probability_of_improvement_over_bc"]["mean"] == pytest.approx((0.5 + 7 / 9) / 2)
    assert set(metrics["aggregate"]) == {"Hopper-v5, Ant-v5", "Hopper-v5"}
    every = {"Hopper-v5": by_env["Hopper-v5"]}
    assert aggregate_section(["bc", "rail", "new"], "bc", every, {}).count("\nAcross ") == 1
