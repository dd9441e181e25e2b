"""`reports/paper.md`, its figures and `metrics/paper/*.json`, from the grid's stored cells alone.

Every number is a D4RL score; a seed's score is the mean over its evaluation episodes. Cells show the mean
over seeds with a 95% bootstrap CI; a cell is bold only when its seed-paired difference to every other
method in the row has a CI above 0. Missing cells print "—"; cells with fewer seeds than the grid's say so.
A difference between cells computed on two CPUs (two builds of the data sets and two sets of floats) is marked
†: its CI covers the seeds' spread, not the builds'.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter, MaxNLocator

from rail import stats
from rail.config import Params
from rail.grid.spec import (
    Cell,
    DataSpec,
    PaperConfig,
    coverage_data,
    data_spec,
    demonstrator_cell,
    discriminator_cell,
    offline_cell,
    online_cell,
    online_variant,
    seed_blocks,
    tsne_cell,
)
from rail.grid.store import ResultStore
from rail.io import atomic_path
from rail.methods.online import DEFAULT_START, frozen_baseline, is_frozen, start_method
from rail.paper import COVERAGE, OFFLINE, OURS_TO_PAPER, REGULARISER, SIGMAS, STABILITY
from rail.telemetry.plots import save_figure
from rail.telemetry.tables import markdown_table

FAR_FROM_PAPER = 15.0  # points; such cells get a line under their table
BUILD_CAVEAT = (
    "the two cells were computed on different CPUs, so on other builds of the data sets and other floats, and "
    "the difference carries that slack beyond its CI (the same method moved by up to 17 points between two "
    'builds on Hopper: docs/kalman.md, "Hopper\'s Kalman rows on one build")'
)

Scores = dict[int, float]  # seed -> score
Builds = dict[int, str]  # seed -> the CPU that computed its cell
CROSS_BUILD = "†"


@dataclass(frozen=True)
class Grid:
    paper: PaperConfig
    params: Params
    store: ResultStore

    def scores(self, data: DataSpec, method: str) -> dict[str, dict[float, Scores]]:
        """space -> σ -> seed -> score, over the blocks stored so far."""
        out: dict[str, dict[float, Scores]] = {}
        for block in self.paper.blocks(data.env_id, method):
            result = self.store.load(offline_cell(self.params, data, method, block))
            if result is None:
                continue
            for space, by_sigma in result["evaluation"].items():
                for key, cell in by_sigma.items():
                    per_seed = np.asarray(cell["scores"]).mean(axis=1)
                    out.setdefault(space, {}).setdefault(float(key.split("=")[1]), {}).update(
                        zip(block, per_seed.tolist(), strict=True)
                    )
        return out

    def builds(self, data: DataSpec, method: str) -> Builds:
        """seed -> the CPU that computed its stored offline cell, where the cell recorded one."""
        blocks = self.paper.blocks(data.env_id, method)
        return cell_builds(self.store, [offline_cell(self.params, data, method, b) for b in blocks])

    def deployed(self, data: DataSpec, method: str) -> dict[int, str]:
        """seed -> the digest of the policy (and estimator) its offline cell evaluated, where recorded."""
        out: dict[int, str] = {}
        for block in self.paper.blocks(data.env_id, method):
            result = self.store.load(offline_cell(self.params, data, method, block)) or {}
            if "deployed" in result:
                out |= dict(zip(block, result["deployed"], strict=True))
        return out

    def demonstrator(self, data: DataSpec) -> dict[str, dict[float, Scores]]:
        """space -> σ -> episode -> score of the agent that recorded D_E (one agent: its episodes are the
        samples of its CI)."""
        cell = demonstrator_cell(self.params, data)
        result = self.store.load(cell) if cell is not None else None
        if result is None:
            return {}
        return {
            space: {
                float(key.split("=")[1]): dict(enumerate(np.asarray(scores["scores"])[0].tolist()))
                for key, scores in by_sigma.items()
            }
            for space, by_sigma in result["evaluation"].items()
        }


def cell_builds(store: ResultStore, cells: list[Cell]) -> Builds:
    """seed -> the CPU that computed its stored cell, over cells of disjoint seeds, where recorded."""
    out: Builds = {}
    for cell in cells:
        cpu = store.cpu(cell)
        if cpu is not None:
            out |= dict.fromkeys(cell.seeds, cpu.split(" @ ")[0])  # one model, whatever its clock
    return out


def online_builds(grid: Grid, env_id: str, method: str, sigma: float, space: str) -> Builds:
    """seed -> the CPU that computed its stored online cell (which trained the offline policies it deploys)."""
    data, blocks = data_spec(grid.params, env_id), seed_blocks(grid.paper.seeds, grid.paper.seeds_per_cell)
    return cell_builds(grid.store, [online_cell(grid.params, data, method, sigma, space, b) for b in blocks])


def online_runs(grid: Grid, env_id: str, method: str, sigma: float, space: str) -> dict[int, dict[str, Any]]:
    """seed -> its stored run (its summary, the digest of what it started from where recorded, its episodes),
    over the blocks stored so far."""
    data, runs = data_spec(grid.params, env_id), {}
    for block in seed_blocks(grid.paper.seeds, grid.paper.seeds_per_cell):
        result = grid.store.load(online_cell(grid.params, data, method, sigma, space, block))
        if result is not None:
            runs |= {int(seed): run for seed, run in result["runs"].items()}
    return runs


def deployed_line(grid: Grid, started: dict[tuple[str, str, float], dict[int, str]]) -> str:
    """Whether each online run started from the very weights its START method's offline cell evaluated
    (`started`: (env, method, σ) -> seed -> the digest its run recorded): a cell retrains them where its node's
    cache lacks them, and float rounding (another CPU, other threads) makes them other weights, so its
    Δ frozen may compare two trainings."""
    same, differing, other, evaluated = 0, 0, [], {}
    for (env_id, method, sigma), digests in started.items():
        start = (env_id, start_method(method))
        if start not in evaluated:
            evaluated[start] = grid.deployed(data_spec(grid.params, env_id), start[1])
        seeds = [s for s in sorted(digests) if s in evaluated[start]]
        differ = [s for s in seeds if digests[s] != evaluated[start][s]]
        same, differing = same + len(seeds) - len(differ), differing + len(differ)
        if differ:
            other.append(f"{env_id} {method} σ = {sigma:g} (seeds {', '.join(map(str, differ))})")
    if not same and not differing:
        return ""
    text = (
        f"Deployed weights: {same} of {same + differing} online runs recording them "
        "started from the policy and filter that the offline table evaluated for their seed"
    )
    return text + (f"; other weights: {'; '.join(other)}.\n\n" if other else ".\n\n")


def ema_l1(scores: np.ndarray, alpha: float) -> float:
    """Mean |x_t − m_t| with m_0 = x_0, m_t = α x_t + (1 − α) m_{t−1}: the paper's learning stability."""
    m, total = scores[0], 0.0
    for x in scores:
        m = alpha * x + (1 - alpha) * m
        total += abs(x - m)
    return total / len(scores)


def _values(scores: Scores) -> np.ndarray:
    return np.array([scores[s] for s in sorted(scores)])


def _paired(a: Scores, b: Scores) -> stats.Interval | None:
    common = sorted(set(a) & set(b))
    if len(common) < 2:
        return None
    return stats.paired_difference(np.array([a[s] for s in common]), np.array([b[s] for s in common]))


def pairwise_line(label: str, score: dict[str, Scores], builds: dict[str, Builds] | None = None) -> str:
    """Which seed-paired differences between the methods of one env and σ are real (95% CI excluding 0), and
    for the rest how many seeds would resolve them at the measured spread; † where the two are of two builds."""
    real, noise = [], []
    names = [m for m in score if len(score[m]) >= 2]
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            common = sorted(set(score[a]) & set(score[b]))
            if len(common) < 2:
                continue
            d = np.array([score[a][s] - score[b][s] for s in common])
            diff, mark = stats.mean_ci(d), _build_mark(builds, a, b)
            if diff.excludes(0.0):
                hi, lo = (a, b) if diff.mean > 0 else (b, a)
                real.append(f"{hi} > {lo} ({abs(diff.mean):.1f}){mark}")
            else:
                needed = stats.seeds_to_resolve(d)
                noise.append(f"{a} vs {b} ({_seeds_text(needed)}){mark}")
    return (
        f"- {label}: real: {', '.join(real) or 'none'}; within noise (seeds that would resolve it at this "
        f"spread): {', '.join(noise) or 'none'}"
    )


def verdict_line(
    label: str, score: dict[str, Scores], method: str = "rail", builds: dict[str, Builds] | None = None
) -> str | None:
    """Plainly, whether `method`'s online phase beats each other method deploying the same offline policy
    (its frozen baseline first): the seed-paired difference `method` − other with its 95% CI, † where the two
    are of two builds."""
    others = [m for m in score if m != method and start_method(m) == start_method(method)]
    frozen = frozen_baseline(method, list(score))
    others.sort(key=lambda m: m != frozen)
    groups: dict[str, list[str]] = {"beats": [], "below": [], "within noise of": []}
    for other in others:
        diff = _paired(score[method], score[other])
        if diff is not None:
            side = "within noise of" if not diff.excludes(0.0) else "beats" if diff.mean > 0 else "below"
            groups[side].append(f"{other} {diff.text(signed=True)}{_build_mark(builds, method, other)}")
    if not any(groups.values()):
        return None
    parts = [f"{side} {', '.join(items)}" for side, items in groups.items() if items]
    return f"- {label}: {method} {'; '.join(parts)}"


def _seeds_text(needed: int | None) -> str:
    if needed is None or needed > 1000:  # no measurable difference: no number of seeds is worth quoting
        return "> 1000 seeds"
    return f"≈ {needed} seeds"


def best_method(row: dict[str, Scores]) -> str | None:
    """The top method by mean, if its seed-paired difference to every other has a 95% CI above 0
    (`stats.best_cells`); rows with a method of fewer than 2 seeds mark nothing."""
    if len(row) < 2 or min(len(s) for s in row.values()) < 2:
        return None
    intervals = {m: stats.mean_ci(_values(s)) for m, s in row.items()}
    differences = {(a, b): _paired(row[a], row[b]) for a in row for b in row if a < b}
    if any(d is None for d in differences.values()):
        return None
    best = stats.best_cells(intervals, differences)  # type: ignore[arg-type]
    return next(iter(best), None)


def cross_build(a: Builds, b: Builds) -> bool:
    """Whether some seed's two cells were computed on different CPUs (seeds without a record say nothing)."""
    return any(a[s] != b[s] for s in set(a) & set(b))


def _build_mark(builds: dict[str, Builds] | None, a: str, b: str) -> str:
    return CROSS_BUILD if builds is not None and cross_build(builds.get(a, {}), builds.get(b, {})) else ""


def _diff_text(diff: stats.Interval | None, signed: bool = False, across_builds: bool = False) -> str:
    """A paired difference as `mean [low, high]`, * where its CI excludes 0, † where its two cells are of two
    builds; — where there is none."""
    if diff is None:
        return "—"
    mark = CROSS_BUILD if across_builds else ""
    return diff.text(signed=signed) + ("*" if diff.excludes(0.0) else "") + mark


def _delta_row(
    env_id: str, sigma: float, diffs: dict[str, stats.Interval | None], across_builds: dict[str, bool]
) -> list[str]:
    """A row of signed paired differences, one per compared method, marked where they cross builds."""
    return [
        env_id,
        f"{sigma:g}",
        *(_diff_text(d, signed=True, across_builds=across_builds[m]) for m, d in diffs.items()),
    ]


def _cell_text(scores: Scores | None, n_seeds: int, bold: bool, across_builds: bool = False) -> str:
    if not scores:
        return "—"
    ci = stats.mean_ci(_values(scores))
    text = f"{ci.mean:.1f} [{ci.low:.1f}, {ci.high:.1f}]"
    if len(scores) < n_seeds:
        text += f" ({len(scores)} seeds)"
    return f"**{text}**" + (CROSS_BUILD if across_builds else "") if bold else text


def _interval_json(ci: stats.Interval | None) -> dict[str, float] | None:
    return None if ci is None else {"mean": ci.mean, "low": ci.low, "high": ci.high}


def offline_section(grid: Grid, space: str, metrics: dict[str, Any]) -> str:
    paper, n = grid.paper, len(grid.paper.seeds)
    methods, ref = paper.methods, paper.reference
    paper_cols = list(dict.fromkeys(c for by_env in OFFLINE.values() for c in by_env))  # all its columns
    header = ["env", "σ", *methods, "demonstrator", *(f"{c} (paper)" for c in paper_cols)]
    rows, delta_rows, far, below = [], [], [], []
    by_env: dict[str, dict[str, dict[float, Scores]]] = {}
    for env_id in paper.envs:
        data = data_spec(grid.params, env_id)
        by_env[env_id] = {m: grid.scores(data, m).get(space, {}) for m in methods}
        builds = {m: grid.builds(data, m) for m in methods}
        expert = grid.demonstrator(data).get(space, {})
        by_method = metrics.setdefault(env_id, {})
        sigmas = sorted({s for per in by_env[env_id].values() for s in per}) or list(
            grid.params.evaluate.sigmas
        )
        for sigma in sigmas:
            row = {m: by_env[env_id][m].get(sigma, {}) for m in methods}
            top, reported = best_method(row), _paper_numbers(env_id, sigma)
            top_mixed = top is not None and any(
                cross_build(builds[top], builds[m]) for m in methods if row[m]
            )
            if expert.get(sigma):
                ci = stats.mean_ci(_values(expert[sigma]))
                by_method.setdefault("demonstrator", {})[f"sigma={sigma}"] = {"score": _interval_json(ci)}
                best_reported = max(reported.values(), default=None)
                if sigma > 0 and best_reported is not None and best_reported - ci.mean > FAR_FROM_PAPER:
                    below.append(FarCell(env_id, "demonstrator", sigma, ci.mean, best_reported))
            rows.append(
                [
                    env_id,
                    f"{sigma:g}",
                    *(_cell_text(row[m], n, m == top, top_mixed) for m in methods),
                    _cell_text(expert.get(sigma), 0, False),
                    *(f"{reported[c]:.1f}" if c in reported else "—" for c in paper_cols),
                ]
            )
            diffs = {m: _paired(row[m], row[ref]) for m in methods if m != ref}
            mixed = {m: d is not None and cross_build(builds[m], builds[ref]) for m, d in diffs.items()}
            delta_rows.append(_delta_row(env_id, sigma, diffs, mixed))
            for m in methods:
                entry = by_method.setdefault(m, {}).setdefault(f"sigma={sigma}", {})
                if m in diffs:
                    entry[f"delta_to_{ref}"] = _interval_json(diffs[m])
                    entry[f"delta_to_{ref}_across_builds"] = mixed[m]
                if row[m]:
                    ci = stats.mean_ci(_values(row[m]))
                    entry |= {"score": _interval_json(ci), "per_seed": row[m], "best": m == top}
                    col = OURS_TO_PAPER.get(m)
                    if col in reported and abs(ci.mean - reported[col]) > FAR_FROM_PAPER:
                        far.append(FarCell(env_id, m, sigma, ci.mean, reported[col]))
    text = (
        f"D4RL score, `{space}` observation noise: mean over seeds [95% bootstrap CI]; bold = best with every "
        f"seed-paired difference's CI above 0 (only in a row where every method has a result), {CROSS_BUILD} = "
        "some of those differences are to cells of another build (the data section lists them). Demonstrator: "
        f"the agent that recorded D_E, on the same episodes and noise draws (its CI over its "
        f"{grid.params.evaluate.episodes} episodes). Paper: mean of 10 runs.\n\n"
        + markdown_table(header, rows)
    )
    if far:
        text += f"\nMore than {FAR_FROM_PAPER:g} points from the paper (ours vs the paper's, by σ):\n\n"
        text += "".join(f"- {line}\n" for line in far_lines(far))
        causes = far_causes(grid, far)
        if causes:
            text += "\nLikely causes, measured:\n\n" + "".join(f"- {c}\n" for c in causes)
    if below:
        text += (
            f"\nThe demonstrator itself, under this noise, scores more than {FAR_FROM_PAPER:g} points below the "
            "paper's best method (ours vs the paper's best, by σ). A policy cloned from its demonstrations "
            "would have to be far more robust to the noise than the agent that made them:\n\n"
            + "".join(f"- {line}\n" for line in far_lines(below))
        )
    text += (
        f"\nSeed-paired difference to {ref} [95% CI]; * = the CI excludes 0 (a real difference), "
        f"no * = not distinguishable from noise at these seeds; {CROSS_BUILD} = {BUILD_CAVEAT}:\n\n"
        + markdown_table(["env", "σ", *(m for m in methods if m != ref)], delta_rows)
    )
    return text + aggregate_section(methods, ref, by_env, metrics)


def ablation_section(grid: Grid, space: str) -> str:
    """Each of paper.yaml's `ablations` methods against its variants, seed-paired, on every env and σ where
    it has results."""
    parts = []
    for method, variants in grid.paper.ablations.items():
        rows = []
        for env_id in grid.paper.envs:
            data = data_spec(grid.params, env_id)
            mine = grid.scores(data, method).get(space, {})
            theirs = {v: grid.scores(data, v).get(space, {}) for v in variants}
            builds = grid.builds(data, method)
            mixed = {v: cross_build(builds, grid.builds(data, v)) for v in variants}
            for sigma, scores in sorted(mine.items()):
                diffs = {v: _paired(scores, theirs[v].get(sigma, {})) for v in variants}
                rows.append(_delta_row(env_id, sigma, diffs, mixed))
        header = ["env", "σ", *(f"{method} − {v}" for v in variants)]
        parts.append(markdown_table(header, rows) if rows else f"{method}: no result yet.\n")
    return (
        "Seed-paired difference [95% CI] of a method to each variant it is set against in `paper.yaml` "
        f"`ablations` (each lacks or replaces a piece of it); * = the CI excludes 0; {CROSS_BUILD} = {BUILD_CAVEAT}. "
        "Only envs where the method has results."
        "\n\n" + "\n".join(parts)
    )


def _paper_numbers(env_id: str, sigma: float) -> dict[str, float]:
    """The paper's offline table at (env, σ): column -> score; empty where it has none."""
    if sigma not in SIGMAS:
        return {}
    return {c: scores[SIGMAS.index(sigma)] for c, scores in OFFLINE.get(env_id, {}).items()}


# Causes measured here (README, "Why the faithful weighting falls short"), for methods far from the paper.
MEASURED_CAUSES = {
    "rail": "rail: minibatches drawn ∝ w dwell on few rows (w varies 12× within D_E; an effective batch of ≈ 5 "
    "of 64), measured on Hopper; `rail-filter` draws uniformly from the rows with d > 0.5 instead.",
}


@dataclass(frozen=True)
class FarCell:
    """A cell of ours more than FAR_FROM_PAPER points from the paper's number for it."""

    env_id: str
    what: str  # a method, or the demonstrator
    sigma: float
    ours: float
    paper: float


def far_lines(cells: list[FarCell]) -> list[str]:
    """One line per env, each method's far cells together: `rail σ = 0 / 0.05: 64.8 / 26.4 vs 94.5 / 85.3`."""
    lines = []
    for env_id in dict.fromkeys(c.env_id for c in cells):
        parts = []
        for what in dict.fromkeys(c.what for c in cells if c.env_id == env_id):
            mine = [c for c in cells if (c.env_id, c.what) == (env_id, what)]
            sigmas = " / ".join(f"{c.sigma:g}" for c in mine)
            ours = " / ".join(f"{c.ours:.1f}" for c in mine)
            paper = " / ".join(f"{c.paper:.1f}" for c in mine)
            parts.append(f"{what} σ = {sigmas}: {ours} vs {paper}")
        lines.append(f"{env_id}: " + "; ".join(parts))
    return lines


def far_causes(grid: Grid, far: list[FarCell]) -> list[str]:
    """Likely causes of the far cells where one was measured: the method's, and an expert tier that itself
    scores well below the paper's demonstrations (D4RL score of D_E's mean return, under 90)."""
    causes = [text for m, text in MEASURED_CAUSES.items() if any(c.what == m for c in far)]
    for env_id in grid.paper.envs:
        summary = grid.store.load_data(data_spec(grid.params, env_id))
        expert = summary["tiers"]["expert"]["d4rl_score"] if summary else None
        if expert is not None and expert < 90 and any(c.env_id == env_id for c in far):
            causes.append(f"{env_id}: the expert demonstrations themselves score {expert:.0f} (D4RL).")
    return causes


def aggregate_section(
    methods: list[str], ref: str, by_env: dict[str, dict[str, dict[float, Scores]]], metrics: dict[str, Any]
) -> str:
    """Across envs: IQM per method and the probability of improvement over the reference, per σ. First over
    every env, for the methods with results on all of them; then, where that leaves methods out, over the
    envs on which every method has results (an IQM is only comparable over the same envs)."""
    everywhere = [m for m in methods if all(by_env[e][m] for e in by_env)]
    complete = [e for e in by_env if all(by_env[e][m] for m in methods)]
    views = [(list(by_env), everywhere)]
    if everywhere != methods:
        views.append((complete, methods))
    text = ""
    for envs, shown in views:
        if envs and ref in shown and len(shown) > 1:
            left_out = [m for m in methods if m not in shown]
            text += _aggregate(by_env, envs, shown, ref, left_out, metrics.setdefault("aggregate", {}))
    return text


def _aggregate(
    by_env: dict[str, dict[str, dict[float, Scores]]],
    envs: list[str],
    methods: list[str],
    ref: str,
    left_out: list[str],
    metrics: dict[str, Any],
) -> str:
    """The IQM and probability-of-improvement tables of `methods` over `envs`, on their shared seeds."""
    iqm_rows, poi_rows = [], []
    view = metrics.setdefault(", ".join(envs), {})
    for sigma in sorted({s for e in envs for s in by_env[e][ref]}):
        seeds = sorted(set.intersection(*(set(by_env[e][m].get(sigma, {})) for e in envs for m in methods)))
        if len(seeds) < 2:
            continue
        matrix = {m: np.array([[by_env[e][m][sigma][s] for e in envs] for s in seeds]) for m in methods}
        iqm_rows.append([f"{sigma:g}"])
        poi_rows.append([f"{sigma:g}"])
        for m in methods:
            iqm = stats.iqm_ci(matrix[m])
            iqm_rows[-1].append(iqm.text())
            entry = view.setdefault(m, {}).setdefault(f"sigma={sigma}", {})
            entry["iqm"] = _interval_json(iqm)
            if m != ref:
                poi = stats.probability_of_improvement_ci(matrix[m], matrix[ref])
                poi_rows[-1].append(poi.text(2))
                entry[f"probability_of_improvement_over_{ref}"] = _interval_json(poi)
    if not iqm_rows:
        return ""
    without = f"; without {', '.join(left_out)}, not on every env" if left_out else ""
    return (
        f"\nAcross {len(envs)} env(s) ({', '.join(envs)}{without}), IQM of the seed scores [95% "
        "stratified-bootstrap CI]:\n\n"
        + markdown_table(["σ", *methods], iqm_rows)
        + f"\nProbability that a seed of the method scores above a seed of {ref} on the same env, averaged over "
        "these envs [95% CI]; 0.5 = no difference:\n\n"
        + markdown_table(["σ", *(m for m in methods if m != ref)], poi_rows)
    )


def data_section(grid: Grid) -> str:
    """What each env's main data set turned out to be: the demonstrators' returns and the GMM sizes."""
    rows, rebuilt = [], []
    for env_id in grid.paper.envs:
        record = grid.store.data_record(data_spec(grid.params, env_id))
        if record is None:
            rows.append([env_id, "—", "—", "—"])
            continue
        summary = record["summary"]
        roles = summary.get("roles") or {}
        who = ", ".join(f"{k} {roles[k]}" for k in ("expert", "medium") if k in roles) or "—"
        rows.append(
            [env_id, who, _tiers_text(summary), f"{summary['gmm']['expert']} / {summary['gmm']['supp']}"]
        )
        # two rebuilds may differ only where the report does not look (the demonstrators' probe returns)
        rebuilt += dict.fromkeys(
            f"- {env_id}, on {r['cpu']}: {_tiers_text(r['summary'])}" for r in record.get("rebuilds", [])
        )
    text = (
        "Tiers: transitions (D4RL score of their mean episode return); K: GMM components (expert / supp):\n\n"
        + markdown_table(["env", "demonstrators", "tiers", "K"], rows)
    )
    if rebuilt:
        text += (
            '\nRebuilt from the same settings on another CPU, whose floats give other episodes (README, "What '
            'reproduces"); the cells computed there rest on that build:\n\n' + "\n".join(rebuilt) + "\n"
        )
    lines = [found for env_id in grid.paper.envs if (found := builds_line(grid, env_id))]
    if len({cpu for _, cpus in lines for cpu in cpus}) > 1:
        text += (
            f"\nThe CPU that computed each method's offline cells (a difference between two builds is marked "
            f"{CROSS_BUILD} in the tables):\n\n" + "\n".join(line for line, _ in lines) + "\n"
        )
    return text


def builds_line(grid: Grid, env_id: str) -> tuple[str, set[str]] | None:
    """`- env: CPU: methods; ...` over the env's stored offline cells (a method split across CPUs is named
    under each, with its seeds there), and the CPUs named; None if no cell recorded its CPU."""
    data, by_cpu = data_spec(grid.params, env_id), {}
    for method in grid.paper.methods:
        builds = grid.builds(data, method)
        for cpu in sorted(set(builds.values())):
            seeds = [s for s, c in sorted(builds.items()) if c == cpu]
            split = len(set(builds.values())) > 1
            by_cpu.setdefault(cpu, []).append(
                f"{method} (seeds {', '.join(map(str, seeds))})" if split else method
            )
    if not by_cpu:
        return None
    return f"- {env_id}: " + "; ".join(f"{cpu}: {', '.join(ms)}" for cpu, ms in by_cpu.items()), set(by_cpu)


def _tiers_text(summary: dict[str, Any]) -> str:
    return "; ".join(f"{t} {s['transitions']:,} ({s['d4rl_score']:.0f})" for t, s in summary["tiers"].items())


def regulariser_section(grid: Grid) -> str:
    """The paper's regulariser table: ISWBC vs RAIL at σ = 0 (no noise, so the noise space is moot)."""
    n, space = len(grid.paper.seeds), grid.params.evaluate.noise_spaces[0]
    rows = {"iswbc": ["ISWBC (ours)"], "rail": ["RAIL (ours)"], "diff": ["RAIL − ISWBC, seed-paired"]}
    paper_rows = [["ISWBC (paper)"], ["RAIL (paper)"]]
    for env_id in grid.paper.envs:
        data = data_spec(grid.params, env_id)
        s = {m: grid.scores(data, m).get(space, {}).get(0.0, {}) for m in ("iswbc", "rail")}
        for m in ("iswbc", "rail"):
            rows[m].append(_cell_text(s[m], n, False))
        diff = _paired(s["rail"], s["iswbc"])
        rows["diff"].append("—" if diff is None else diff.text(signed=True))
        paper_rows[0].append(f"{REGULARISER[env_id][0]:.1f}")
        paper_rows[1].append(f"{REGULARISER[env_id][1]:.1f}")
    return "σ = 0, D4RL score [95% CI]:\n\n" + markdown_table(
        ["", *grid.paper.envs], [*rows.values(), *paper_rows]
    )


def coverage_section(grid: Grid, metrics: dict[str, Any]) -> str:
    paper, n = grid.paper, len(grid.paper.seeds)
    parts = []
    for space in grid.params.evaluate.noise_spaces:
        for sigma, reported in COVERAGE.items():
            rows, by_set = [], {}
            for name, tiers in paper.coverage.sets.items():
                row = [name]
                for env_id in paper.envs:
                    data = coverage_data(grid.params, env_id, tiers)
                    scores = grid.scores(data, paper.coverage.method).get(space, {}).get(sigma)
                    by_set.setdefault(name, {})[env_id] = scores or {}
                    if scores:
                        metrics.setdefault(space, {}).setdefault(env_id, {}).setdefault(name, {})[
                            f"sigma={sigma}"
                        ] = {"score": _interval_json(stats.mean_ci(_values(scores))), "per_seed": scores}
                    theirs = reported.get(name, {}).get(env_id)
                    row.append(
                        f"{_cell_text(scores, n, False)} ({'—' if theirs is None else f'{theirs:.1f}'})"
                    )
                rows.append(row)
            if len(by_set) >= 2:
                rows.append(coverage_gain_row(by_set, paper.envs))
            parts.append(
                f"`{space}` noise, σ = {sigma:g}: {paper.coverage.method} [95% CI] (paper's RAIL in brackets); "
                "the last row: the last set minus the first, seed-paired [95% CI], * = excludes 0 "
                "(the paper: wider coverage, higher score)"
                f"\n\n" + markdown_table(["supplementary", *paper.envs], rows)
            )
    return "\n".join(parts)


def coverage_gain_row(by_set: dict[str, dict[str, Scores]], envs: list[str]) -> list[str]:
    """The last coverage set's score minus the first's (paper.yaml lists them narrow to wide), per env,
    seed-paired (same seeds and evaluation episodes)."""
    names = list(by_set)
    narrow, wide = names[0], names[-1]
    row = [f"{wide} − {narrow}"]
    for env_id in envs:
        diff = _paired(by_set[wide][env_id], by_set[narrow][env_id])
        row.append(_diff_text(diff))
    return row


def tsne_figure(grid: Grid, path: Path) -> int:
    envs = [e for e in grid.paper.envs if grid.store.has(tsne_cell(grid.paper, data_spec(grid.params, e)))]
    if not envs:
        return 0
    fig = Figure(figsize=(4.5 * len(envs), 4.2), layout="constrained")
    axes = fig.subplots(1, len(envs), squeeze=False)[0]
    for ax, env_id in zip(axes, envs, strict=True):
        result = grid.store.load(tsne_cell(grid.paper, data_spec(grid.params, env_id)))
        xy, tier = np.asarray(result["xy"]), np.asarray(result["tier"])
        for name, colour in (("supplementary", "tab:gray"), ("expert", "tab:red")):
            mask = tier == "expert" if name == "expert" else tier != "expert"
            ax.scatter(xy[mask, 0], xy[mask, 1], s=3, alpha=0.5, c=colour, label=f"{name} ({mask.sum()})")
        ax.set(title=env_id, xticks=[], yticks=[])
        ax.legend(loc="lower right", markerscale=4, fontsize=8)
    fig.suptitle("t-SNE of z-scored states: expert vs supplementary demonstrations")
    save_figure(fig, path)
    return len(envs)


def discriminator_figure(grid: Grid, curves: dict[tuple[str, int, str], dict[str, Any]], path: Path) -> int:
    """One row per env with any stored curve, one column per D_E size; returns the number of curves."""
    sizes = grid.paper.discriminator_sizes
    envs = [e for e in grid.paper.envs if any(key[0] == e for key in curves)]
    if not envs:  # no empty figure beside a report that says "none yet"
        path.unlink(missing_ok=True)
        return 0
    columns = sizes.expert_episodes
    fig = Figure(figsize=(4.5 * len(columns), 3.4 * len(envs)), layout="constrained")
    axes = fig.subplots(len(envs), len(columns), squeeze=False)
    for r, env_id in enumerate(envs):
        for c, episodes in enumerate(columns):
            ax = axes[r][c]
            panel = [(m, curves[key]) for m in sizes.methods if (key := (env_id, episodes, m)) in curves]
            rows = next(
                (
                    f"\n{x['expert_train_rows']:,} expert rows in training"
                    for _, x in panel
                    if "expert_train_rows" in x
                ),
                "",
            )
            for method, result in panel:
                log = result["log"]
                ax.plot([x["step"] for x in log], [x["disc_loss_held_out"] for x in log], label=method)
            ax.set(title=f"{env_id}: D_E = {episodes} episodes{rows}", xlabel="discriminator step")
            ax.set_ylabel("held-out L_disc")
            if not ax.lines:
                _not_computed(ax)
                continue
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
            ax.grid(alpha=0.3)
            ax.legend()
    fig.suptitle(f"Discriminator held-out loss (mean of seeds {sizes.seeds}), D_S fixed")
    save_figure(fig, path)
    return len(curves)


def _not_computed(ax: Any) -> None:
    """A panel of a figure's grid whose cells have no result yet: says so instead of empty axes."""
    ax.text(0.5, 0.5, "not computed yet", ha="center", va="center", transform=ax.transAxes)
    ax.set(xticks=[], yticks=[])


def discriminator_table(curves: dict[tuple[str, int, str], dict[str, Any]]) -> str:
    """The figure's numbers: held-out L_disc at the first and last log and at its minimum, per curve."""
    rows = []
    for (env_id, episodes, method), result in curves.items():
        losses = [x["disc_loss_held_out"] for x in result["log"]]
        best = int(np.argmin(losses))
        rows.append(
            [
                env_id,
                f"{episodes} ({result.get('expert_train_rows', 0):,})",
                method,
                f"{losses[0]:.3f}",
                f"{losses[best]:.3f} (step {result['log'][best]['step']:,})",
                f"{losses[-1]:.3f}",
            ]
        )
    if not rows:
        return ""
    header = ["env", "D_E episodes (training rows)", "method", "first", "lowest", "last"]
    return "Held-out L_disc, mean of the seeds:\n\n" + markdown_table(header, rows)


def _size_results(grid: Grid) -> dict[tuple[str, int, str], dict[str, Any]]:
    """The stored discriminator-size cells, by (env, D_E episodes, method)."""
    sizes = grid.paper.discriminator_sizes
    results = {}
    for env_id in grid.paper.envs:
        for episodes in sizes.expert_episodes:
            data = data_spec(grid.params, env_id, expert_episodes=episodes)
            for method in sizes.methods:
                result = grid.store.load(discriminator_cell(grid.params, data, method, tuple(sizes.seeds)))
                if result is not None:
                    results[(env_id, episodes, method)] = result
    return results


def online_section(grid: Grid, space: str, figure: Path, metrics: dict[str, Any]) -> str:
    """Per env and σ: each method's mean score over its episodes, the paired difference to `frozen`, update
    counts, the shifted fraction; the learning-stability table; RAIL vs RAIL-UTM."""
    cfg, n = grid.paper.online, len(grid.paper.seeds)
    rows, stability, utm, curves, pairwise, verdicts, started = [], {}, [], {}, [], [], {}
    costs = grid.store.costs()
    for env_id in grid.paper.envs:
        for sigma in cfg.sigmas:
            stored = {m: online_runs(grid, env_id, m, sigma, space) for m in cfg.methods}
            runs = {m: {s: run["episodes"] for s, run in stored[m].items()} for m in stored}
            for m, by_seed in stored.items():
                started[env_id, m, sigma] = {s: r["deployed"] for s, r in by_seed.items() if "deployed" in r}
            score = {
                m: {s: float(np.mean([e["score"] for e in r])) for s, r in runs[m].items()} for m in runs
            }
            builds = {m: online_builds(grid, env_id, m, sigma, space) for m in runs}
            seconds = _update_seconds(costs, env_id, online_variant(sigma, space))
            label = f"{env_id}, σ = {sigma:g}"
            if sum(bool(r) for r in runs.values()) >= 2:
                pairwise.append(pairwise_line(label, score, builds))
            if runs.get("rail") and (verdict := verdict_line(label, score, builds=builds)):
                verdicts.append(verdict)
            for m in (m for m in cfg.methods if runs[m]):
                curves.setdefault((env_id, sigma), {})[m] = np.array(
                    [[e["score"] for e in runs[m][s]] for s in sorted(runs[m])]
                )
                frozen = frozen_baseline(m, cfg.methods)
                baseline = (score.get(frozen, {}), builds[frozen]) if frozen else None
                cell = OnlineCell.of(runs[m], score[m], builds[m], baseline)
                entry = metrics.setdefault(env_id, {}).setdefault(m, {})
                entry[f"sigma={sigma}"] = cell.metrics()
                rows.append([env_id, f"{sigma:g}", m, *cell.cells(n, seconds.get(m))])
                if sigma == max(cfg.sigmas):
                    l1 = {
                        s: ema_l1(np.array([e["score"] for e in r]), cfg.stability_ema)
                        for s, r in runs[m].items()
                    }
                    stability.setdefault(m, {})[env_id] = l1
                    entry[f"sigma={sigma}"]["stability_l1"] = _interval_json(stats.mean_ci(_values(l1)))
            if runs.get("rail") and runs.get("rail-noutm"):
                utm.append(_utm_row(env_id, sigma, runs, score, seconds))
    if not rows:
        return "No online cell computed yet.\n"
    figures = online_figures(curves, list(grid.paper.envs), sorted(cfg.sigmas), figure)
    return _online_text(grid, rows, deployed_line(grid, started), pairwise, verdicts, stability, utm, figures)


@dataclass(frozen=True)
class OnlineCell:
    """One method's runs at one (env, σ): their scores and what they cost."""

    score: Scores  # seed -> mean score over the run's episodes
    diff: stats.Interval | None  # seed-paired, to the method's frozen baseline
    updates: float  # per run
    gradient_steps: float  # per run
    shifted: float  # share of steps with κ < κ_TH
    across_builds: bool  # its frozen baseline's cells were computed on another CPU

    @classmethod
    def of(
        cls, runs: dict[int, list[dict]], score: Scores, builds: Builds, frozen: tuple[Scores, Builds] | None
    ) -> OnlineCell:
        """`frozen`: the frozen baseline's scores and builds, if the method has one."""
        per_run = {
            k: float(np.mean([sum(e[k] for e in r) for r in runs.values()]))
            for k in ("updates", "gradient_steps")
        }
        eps = [e for r in runs.values() for e in r]
        shifted = float(np.average([e["shifted_fraction"] for e in eps], weights=[e["steps"] for e in eps]))
        diff = _paired(score, frozen[0]) if frozen is not None else None
        mixed = frozen is not None and cross_build(builds, frozen[1])
        return cls(score, diff, per_run["updates"], per_run["gradient_steps"], shifted, mixed)

    def metrics(self) -> dict[str, Any]:
        return {
            "score": _interval_json(stats.mean_ci(_values(self.score))),
            "per_seed": self.score,
            "delta_to_frozen": _interval_json(self.diff),
            "delta_to_frozen_across_builds": self.across_builds,
            "updates_per_run": self.updates,
            "shifted_fraction": self.shifted,
        }

    def cells(self, n_seeds: int, seconds: dict[int, float] | None) -> list[str]:
        return [
            _cell_text(self.score, n_seeds, False),
            _diff_text(self.diff, across_builds=self.across_builds),
            f"{self.updates:.1f}",
            f"{self.gradient_steps:.0f}",
            f"{np.mean(list(seconds.values())):.1f}" if seconds else "—",
            f"{self.shifted:.0%}",
        ]


def _online_text(
    grid: Grid,
    rows: list[list[str]],
    deployed: str,
    pairwise: list[str],
    verdicts: list[str],
    stability: dict[str, dict[str, Scores]],
    utm: list[list[str]],
    figures: list[Path],
) -> str:
    cfg, n, envs = grid.paper.online, len(grid.paper.seeds), grid.paper.envs
    text = (
        "D4RL score of the episodes of each run (mean over seeds [95% CI]); Δ frozen: seed-paired difference to "
        "the same offline policy deployed frozen, acting as the method acts (a method without a learner: `frozen` "
        "for RAIL's; `frozen-mean`'s and `frozen-tempered`'s are to `frozen`: what sampling the actions costs "
        f"against μ(s) and against μ(s) + {grid.params.online.temperature}·σ(s)·ε) [95% CI], * = excludes 0, "
        f"{CROSS_BUILD} = {BUILD_CAVEAT} (an online cell trains the offline policies it deploys on its own CPU); "
        "updates, gradient steps and update wall seconds "
        "(on the CPU that ran the cell, costs.jsonl) per run; shifted: steps with κ < κ_TH.\n\n"
        + markdown_table(
            ["env", "σ", "method", "score", "Δ frozen", "updates", "gradient steps", "update s", "shifted"],
            rows,
        )
        + "\n"
        + deployed
        + "Does RAIL's online phase beat its frozen policy and the methods deploying the same offline policy? "
        "rail − method, seed-paired [95% CI]; beats / below: the CI excludes 0, within noise: it does not.\n\n"
        + "\n".join(verdicts)
        + "\n\nSeed-paired differences between every two methods (score points):\n\n"
        + "\n".join(pairwise)
        + "\n\n"
        + "".join(f"![online: {name}](paper/{name})\n\n" for name in (f.name for f in figures))
        + f"Learning stability, σ = {max(cfg.sigmas):g}: mean |score − EMA(score)| over a run's episodes (EMA α = "
        f"{cfg.stability_ema:g}; lower = steadier) [95% CI]; paper: GAIL / RAIL in brackets.\n\n"
        + markdown_table(
            ["method", *envs],
            [[m, *(_cell_text(per.get(e), n, False) for e in envs)] for m, per in stability.items()]
            + [[f"{k} (paper)", *(f"{v[e]:.1f}" for e in envs)] for k, v in STABILITY.items()],
        )
    )
    if utm:
        text += (
            "\nUpdate time management: RAIL (updates on a persisting shift) vs RAIL-UTM (rail-noutm: every N_ds "
            "steps). Gradient steps are exact; update wall time is this machine's (costs.jsonl); Δ score is "
            "seed-paired [95% CI]. Paper: RAIL ≈ 54% less training time, and a higher return.\n\n"
            + markdown_table(
                [
                    "env",
                    "σ",
                    "gradient steps rail / noutm",
                    "update seconds rail / noutm",
                    "Δ score rail − noutm",
                ],
                utm,
            )
        )
    return text


def _update_seconds(costs: list[dict[str, Any]], env_id: str, variant: str) -> dict[str, dict[int, float]]:
    """method -> seed -> update wall seconds of its run, from the online tasks' cost lines (the latest)."""
    out: dict[str, dict[int, float]] = {}
    for c in costs:
        per_seed = isinstance(c.get("update_seconds"), list) and "seeds_list" in c
        if per_seed and c["task"] == "online" and c["env_id"] == env_id and c.get("variant") == variant:
            out.setdefault(c["method"], {}).update(zip(c["seeds_list"], c["update_seconds"], strict=True))
    return out


def _ratio(a: Scores, b: Scores) -> stats.Interval | None:
    """The mean over common seeds of a/b, with its CI."""
    common = [s for s in sorted(set(a) & set(b)) if b[s] > 0]
    return stats.mean_ci(np.array([a[s] / b[s] for s in common])) if len(common) >= 2 else None


def _utm_row(
    env_id: str,
    sigma: float,
    runs: dict[str, dict[int, list[dict[str, Any]]]],
    score: dict[str, Scores],
    seconds: dict[str, dict[int, float]],
) -> list[str]:
    pair = ("rail", "rail-noutm")
    steps = {m: {s: float(sum(e["gradient_steps"] for e in r)) for s, r in runs[m].items()} for m in pair}
    cells = [
        _ratio(steps[pair[0]], steps[pair[1]]),
        _ratio(seconds.get(pair[0], {}), seconds.get(pair[1], {})),
    ]
    diff = _paired(score[pair[0]], score[pair[1]])
    return [
        env_id,
        f"{sigma:g}",
        *("—" if c is None else c.text(2) for c in cells),
        _diff_text(diff),
    ]


def online_figures(
    curves: dict[tuple[str, float], dict[str, np.ndarray]], envs: list[str], sigmas: list[float], figure: Path
) -> list[Path]:
    """One figure per offline policy deployed, since methods are compared with those that deploy the same one:
    `figure` for RAIL's, `STEM-START.png` beside it for another START's (each at its own scale)."""
    by_start: dict[str, dict[tuple[str, float], dict[str, np.ndarray]]] = {}
    for key, methods in curves.items():
        for m, scores in methods.items():
            by_start.setdefault(start_method(m), {}).setdefault(key, {})[m] = scores
    paths = []
    for start, group in sorted(by_start.items(), key=lambda item: item[0] != DEFAULT_START):
        path = figure if start == DEFAULT_START else figure.with_name(f"{figure.stem}-{start}{figure.suffix}")
        _online_figure(group, envs, sigmas, path)
        paths.append(path)
    return paths


def _distinct_colours(n: int) -> list[Any]:
    """n colours no two of which are alike (tab10's, then black, then Dark2's; tab20's pale pairs are not)."""
    palette = [*colormaps["tab10"].colors, "black", *colormaps["Dark2"].colors]
    return [palette[k % len(palette)] for k in range(n)]


def _online_figure(
    curves: dict[tuple[str, float], dict[str, np.ndarray]], envs: list[str], sigmas: list[float], path: Path
) -> None:
    """Score over episodes, mean over seeds with a 95% bootstrap band, one panel per env and σ of the grid
    (a panel without a cell says so)."""
    fig = Figure(figsize=(5.5 * len(sigmas), 3.6 * len(envs)), layout="constrained")
    axes = fig.subplots(len(envs), len(sigmas), squeeze=False)
    methods_drawn = dict.fromkeys(m for ms in curves.values() for m in ms)
    colours = dict(zip(methods_drawn, _distinct_colours(len(methods_drawn)), strict=True))
    for (env_id, sigma), methods in curves.items():
        ax = axes[envs.index(env_id)][sigmas.index(sigma)]
        for m, scores in methods.items():  # (seeds, episodes)
            x = np.arange(1, scores.shape[1] + 1)
            ci = [stats.mean_ci(scores[:, t]) for t in range(scores.shape[1])]
            # dashed: a frozen method, the baseline its learners are read against
            style = "--" if is_frozen(m) else "-"
            ax.plot(x, [c.mean for c in ci], style, color=colours[m], label=m)
            ax.fill_between(x, [c.low for c in ci], [c.high for c in ci], color=colours[m], alpha=0.15)
        seeds = sorted({scores.shape[0] for scores in methods.values()})
        title = f"{env_id}, σ = {sigma:g} ({'/'.join(map(str, seeds))} seeds)"
        ax.set(title=title, xlabel="episode", ylabel="D4RL score")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    for r, env_id in enumerate(envs):
        for c, sigma in enumerate(sigmas):
            if (env_id, sigma) not in curves:
                axes[r][c].set(title=f"{env_id}, σ = {sigma:g}")
                _not_computed(axes[r][c])
    # one legend for every panel, below them: inside a panel it hides the curves
    handles = {h.get_label(): h for ax in axes.flat for h in ax.get_lines()}
    fig.legend(handles.values(), handles.keys(), loc="outside lower center", ncols=min(len(handles), 6))
    save_figure(fig, path)


def write_paper_report(paper: PaperConfig, params: Params, reports: Path, metrics_dir: Path) -> str:
    grid = Grid(paper, params, ResultStore(Path(paper.results)))
    metrics: dict[str, Any] = {}
    parts = [
        "# The paper, regenerated\n\n"
        f"`make paper` from `paper.yaml` + `params.yaml`: {len(paper.envs)} envs × {len(paper.methods)} methods × "
        f'{len(paper.seeds)} seeds; per-cell results in `{paper.results}/` (README, "The paper grid"). '
        "95% CIs are percentile bootstrap intervals over seeds (stratified over envs for the aggregates).\n"
    ]
    parts.append("## Data\n\n" + data_section(grid))
    for i, space in enumerate(params.evaluate.noise_spaces):
        metrics[space] = {}
        title = "Headline: offline table" if i == 0 else "Second offline table"
        parts.append(f"## {title}, `{space}` noise\n\n" + offline_section(grid, space, metrics[space]))
    if paper.ablations:
        for space in params.evaluate.noise_spaces:
            parts.append(f"## Ablations, `{space}` noise\n\n" + ablation_section(grid, space))
    parts.append("## Regulariser: ISWBC vs RAIL\n\n" + regulariser_section(grid))
    coverage: dict[str, Any] = {}
    parts.append("## Coverage of the supplementary data\n\n" + coverage_section(grid, coverage))
    figures = reports / "paper"
    n_tsne = tsne_figure(grid, figures / "tsne.png")
    curves = _size_results(grid)
    n_disc = discriminator_figure(grid, curves, figures / "discriminator.png")
    parts.append(
        "## Figures\n\n"
        + ("![t-SNE](paper/tsne.png)\n\n" if n_tsne else "t-SNE: no cell computed yet.\n\n")
        + (
            "![discriminator](paper/discriminator.png)\n\n" + discriminator_table(curves)
            if n_disc
            else "Discriminator sizes: none yet.\n"
        )
    )
    online: dict[str, Any] = {}
    for space in paper.online.noise_spaces:
        online[space] = {}
        parts.append(
            f"## Online phase, `{space}` noise\n\n"
            + online_section(grid, space, figures / f"online-{space}.png", online[space])
        )
    with atomic_path(reports / "paper.md") as tmp:
        tmp.write_text("\n".join(parts))
    for name, content in (("offline", metrics), ("coverage", coverage), ("online", online)):
        with atomic_path(metrics_dir / f"{name}.json") as tmp:
            tmp.write_text(json.dumps(content, indent=1, sort_keys=True) + "\n")
    return f"{reports / 'paper.md'}, {n_tsne} t-SNE panel(s), {n_disc} discriminator curve(s)"
