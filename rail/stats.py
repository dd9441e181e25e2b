"""The statistics that rank methods: bootstrap confidence intervals over seeds, IQM and probability of improvement.

Conventions are rliable's (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"): a run is
one seed's score (the mean over its evaluation episodes), score arrays are (runs, tasks), a bootstrap is
stratified (runs are resampled with replacement within each task, independently per task and, for two
methods, independently per method), and intervals are percentile intervals (arch's `np.percentile` at
100·α/2 and 100·(1 − α/2)).

Backend: rliable 1.2.0. It installs with the pinned numpy 2.4.6 and scipy 1.17.1 and changes no other pin;
its only catch is that the newest arch it allows (arch 7.2.0, rliable needs arch<8) fails to import under
pandas 3.x, so pandas is pinned to 2.3.3. The point estimates `iqm` and `probability_of_improvement` are
rliable's `metrics.aggregate_iqm` and `metrics.probability_of_improvement`. The bootstrap is not rliable's
`library.get_interval_estimates`: that loops in Python over replicates (1.1 s for 10,000 IQM replicates of a
10 × 3 array, 12 s for probability of improvement) and draws from numpy's global random state. Here all
resample indices are drawn at once from a `numpy.random.Generator(seed)` and each statistic is computed for
all replicates in one vectorised call; given the same indices the intervals equal rliable's (tested).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import scipy.stats
from rliable import metrics


@dataclass(frozen=True)
class Interval:
    """A point estimate with its confidence interval [low, high]."""

    mean: float
    low: float
    high: float

    def excludes(self, value: float) -> bool:
        """Whether `value` lies outside [low, high]."""
        return not self.low <= value <= self.high

    def text(self, digits: int = 1, signed: bool = False) -> str:
        """`mean [low, high]`, each with `digits` decimals (and its sign, for a difference)."""
        f = f"{'+' if signed else ''}.{digits}f"
        return f"{self.mean:{f}} [{self.low:{f}}, {self.high:{f}}]"

    def __str__(self) -> str:
        return self.text()

    def __neg__(self) -> Interval:
        return Interval(-self.mean, -self.high, -self.low)


def _scores(x: np.ndarray, ndim: int, name: str) -> np.ndarray:
    """`x` as a finite, non-empty float array of `ndim` dimensions, or ValueError."""
    x = np.asarray(x, dtype=float)
    if x.ndim != ndim or x.size == 0:
        raise ValueError(f"{name}: expected a non-empty {ndim}-D array, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: NaN or infinite values")
    return x


def _indices(rng: np.random.Generator, shape: tuple[int, ...], resamples: int) -> np.ndarray:
    """Stratified resample indices (resamples, runs, tasks): runs drawn with replacement within each task."""
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")
    return rng.integers(0, shape[0], size=(resamples, *shape))


def _resample(scores: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The replicates (resamples, runs, tasks) of `scores` (runs, tasks) at the indices `idx`."""
    return scores[idx, np.arange(scores.shape[1])]


def _percentile(point: float, replicates: np.ndarray, confidence: float) -> Interval:
    """The percentile interval of the bootstrap `replicates` around `point`, as arch computes it."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    alpha = (1.0 - confidence) / 2
    low, high = np.percentile(replicates, [100 * alpha, 100 * (1.0 - alpha)])
    return Interval(float(point), float(low), float(high))


def _iqm_batch(scores: np.ndarray) -> np.ndarray:
    """IQM of each replicate in (resamples, runs, tasks)."""
    return scipy.stats.trim_mean(scores.reshape(len(scores), -1), 0.25, axis=1)


def _improvement_batch(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Probability of improvement of each replicate pair, x (resamples, n, tasks), y (resamples, m, tasks)."""
    xs, ys = x[:, :, None, :], y[:, None, :, :]
    per_task = (xs > ys).mean(axis=(1, 2)) + 0.5 * (xs == ys).mean(axis=(1, 2))
    return per_task.mean(axis=1)


def _stratified_ci(
    scores: np.ndarray,
    point: float,
    statistic: Callable[[np.ndarray], np.ndarray],
    confidence: float,
    resamples: int,
    seed: int,
) -> Interval:
    idx = _indices(np.random.default_rng(seed), scores.shape, resamples)
    return _percentile(point, statistic(_resample(scores, idx)), confidence)


def mean_ci(
    per_seed: np.ndarray, *, confidence: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> Interval:
    """The mean over seeds with its percentile bootstrap CI (seeds resampled); one seed gives a point."""
    x = _scores(per_seed, 1, "per_seed")
    if len(x) == 1:
        return Interval(float(x[0]), float(x[0]), float(x[0]))
    mean = float(x.mean())
    return _stratified_ci(x[:, None], mean, lambda r: r.mean(axis=(1, 2)), confidence, resamples, seed)


def paired_difference(
    a: np.ndarray, b: np.ndarray, *, confidence: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> Interval:
    """mean(a − b) over seed-paired scores (a[i] and b[i] share seed i), with the bootstrap CI of the
    differences; ValueError if the shapes differ."""
    a, b = _scores(a, 1, "a"), _scores(b, 1, "b")
    if a.shape != b.shape:
        raise ValueError(f"paired scores need the same seeds: shapes {a.shape} and {b.shape}")
    return mean_ci(a - b, confidence=confidence, resamples=resamples, seed=seed)


def seeds_to_resolve(differences: np.ndarray, confidence: float = 0.95) -> int | None:
    """Seeds a paired difference needs for its CI to exclude 0 at the measured mean and spread (normal
    approximation: n ≥ (z·sd / |mean|)²); None when the mean difference is 0."""
    d = _scores(differences, 1, "differences")
    mean, sd = abs(float(d.mean())), float(d.std(ddof=1)) if len(d) > 1 else 0.0
    if mean == 0:
        return None
    z = float(scipy.stats.norm.ppf(0.5 + confidence / 2))
    return max(2, int(np.ceil((z * sd / mean) ** 2)))


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all runs × tasks in `scores` (runs, tasks): the mean of the middle 50%."""
    return float(metrics.aggregate_iqm(_scores(scores, 2, "scores")))


def iqm_ci(
    scores: np.ndarray, *, confidence: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> Interval:
    """IQM of `scores` (runs, tasks) with its stratified-bootstrap percentile CI."""
    x = _scores(scores, 2, "scores")
    return _stratified_ci(x, iqm(x), _iqm_batch, confidence, resamples, seed)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) for x (runs_x, tasks), y (runs_y, tasks): the mean over tasks of P(x > y) + ½ P(x = y) over
    all pairs of runs (the Mann–Whitney U divided by runs_x · runs_y)."""
    x, y = _scores(x, 2, "x"), _scores(y, 2, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y need the same tasks: shapes {x.shape} and {y.shape}")
    return float(metrics.probability_of_improvement(x, y))


def probability_of_improvement_ci(
    x: np.ndarray, y: np.ndarray, *, confidence: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> Interval:
    """P(X > Y) with its percentile CI, x and y each resampled by a stratified bootstrap, independently."""
    point = probability_of_improvement(x, y)
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    rng = np.random.default_rng(seed)
    xr = _resample(x, _indices(rng, x.shape, resamples))
    yr = _resample(y, _indices(rng, y.shape, resamples))
    return _percentile(point, _improvement_batch(xr, yr), confidence)


def best_cells(
    intervals: Mapping[str, Interval], differences: Mapping[tuple[str, str], Interval] | None = None
) -> set[str]:
    """The methods to mark best: {the top method by mean} when its lead is clear against every other method
    (the runner-up included), else nothing (so also on a tie).

    With `differences` (seed-paired intervals, `(a, b)` → the CI of a − b, e.g. `paired_difference`; either
    order will do), the lead is clear when every difference top − other has its CI above 0. Without them,
    when the CIs do not overlap: the top's low exceeds every other's high. One method alone is best.
    """
    if not intervals:
        return set()
    top = max(intervals, key=lambda m: intervals[m].mean)
    others = [m for m in intervals if m != top]
    if differences is None:
        clear = all(intervals[top].low > intervals[m].high for m in others)
    else:
        clear = all(_difference(differences, top, m).low > 0 for m in others)
    return {top} if clear else set()


def _difference(differences: Mapping[tuple[str, str], Interval], a: str, b: str) -> Interval:
    """The interval of a − b from `differences`, given as (a, b) or as (b, a)."""
    if (a, b) in differences:
        return differences[a, b]
    if (b, a) in differences:
        return -differences[b, a]
    raise ValueError(f"no paired difference between {a!r} and {b!r}")
