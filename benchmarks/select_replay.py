"""Probe (issue 15): how well could any signal choose the acting rule online? `ccil-kalman-select` plays x̂ and
the posterior pair in turn for `explore` episodes each, then the rule with the lower mean shifted fraction (κ).
Nothing learns but the choice, and each episode's filter and noise depend only on the rule and the episode's
index, so a run of the choice is a replay of the two frozen runs' episodes (ccil-kalman-frozen and
ccil-kalman-posterior-pair-frozen, the same policies): the live cells check this, episode by episode.

The replay then swaps the signal: κ's shifted fraction (the method's), the episode's length (a fall ends it
early: label-free, every deployment sees it) and its return (an oracle the protocol does not give; the bound
of explore-then-greedy choosing). It reads only committed cells of the paper grid (no training, seconds).

    .venv/bin/python benchmarks/select_replay.py [--results results/paper]

docs/kalman.md, "Online: κ chooses how the policy acts".
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rail.stats import Interval, paired_difference

ENVS = ("Hopper-v5", "Walker2d-v5")
RULES = ("ccil-kalman-frozen", "ccil-kalman-posterior-pair-frozen")  # x̂, the pair: rule 0 and 1
LIVE = "ccil-kalman-select"
# signal: (the episode's field, its sign: the choice takes the rule with the lower mean of sign × field)
SIGNALS = {
    "κ shifted fraction": ("shifted_fraction", 1.0),
    "episode length": ("steps", -1.0),
    "return (oracle)": ("return", -1.0),
}
Episodes = list[dict[str, float]]
Runs = dict[tuple[str, float], dict[int, Episodes]]  # (noise space, σ) -> seed -> its episodes


def load_runs(results: Path, env_id: str, method: str) -> Runs:
    """Every stored online cell of `method` on `env_id`, merged by (noise space, σ)."""
    runs: Runs = {}
    for path in sorted((results / "online" / env_id / method).glob("*.json")):
        cell = json.loads(path.read_text())
        settings = cell["config"]["settings"]
        by_seed = runs.setdefault((settings["online"]["noise_space"], settings["sigma"]), {})
        for seed, run in cell["result"]["runs"].items():
            by_seed[int(seed)] = run["episodes"]
    return runs


def choose(rules: tuple[Episodes, Episodes], field: str, sign: float, explore: int) -> list[int]:
    """The rule each episode plays: in turn for `explore` episodes each, then the lower mean of sign × field
    over the episodes it played so far (a tie goes to x̂), as ccil_kalman_select.RuleChoice does."""
    seen: tuple[list[float], list[float]] = ([], [])
    played, rule = [], 0
    for i in range(len(rules[0])):
        played.append(rule)
        seen[rule].append(sign * rules[rule][i][field])
        done = i + 1
        rule = done % 2 if done < 2 * explore else int(np.argmin([np.mean(s) for s in seen]))
    return played


def _mean_score(episodes: Episodes) -> float:
    return float(np.mean([e["score"] for e in episodes]))


def _interval(iv: Interval) -> str:
    return f"{iv.text(signed=True):>19}" + ("*" if iv.excludes(0.0) else " ")


def report(
    env_id: str, key: tuple[str, float], rules: tuple[dict[int, Episodes], ...], live: dict[int, Episodes]
) -> None:
    seeds = sorted(live)
    fixed = [np.array([_mean_score(r[s]) for s in seeds]) for r in rules]
    same = [[0, 0], [0, 0]]  # per rule: the live run's episodes equal to the frozen run's, of all it played
    for s in seeds:  # the rules the live run played, read off its own episodes
        for i, rule in enumerate(choose((live[s], live[s]), *SIGNALS["κ shifted fraction"], 2)):
            same[rule][0] += rules[rule][s][i]["score"] == live[s][i]["score"]
            same[rule][1] += 1
    print(
        f"\n{env_id} {key[0]} σ = {key[1]}: x̂ {fixed[0].mean():.1f}, the pair {fixed[1].mean():.1f}, "
        f"{LIVE} {np.mean([_mean_score(live[s]) for s in seeds]):.1f} "
        f"(its episodes equal to the frozen runs': x̂ {same[0][0]} / {same[0][1]}, the pair {same[1][0]} / {same[1][1]})"
    )
    print(
        f"  {'signal':20} explore  score  − the pair (frozen baseline)  − x̂                   the pair's share"
    )
    for name, (field, sign) in SIGNALS.items():
        for explore in (1, 2):
            played = {s: choose((rules[0][s], rules[1][s]), field, sign, explore) for s in seeds}
            score = np.array([_mean_score([rules[r][s][i] for i, r in enumerate(played[s])]) for s in seeds])
            share = np.mean([np.mean(played[s][2 * explore :]) for s in seeds])
            print(
                f"  {name:20} {explore:7} {score.mean():6.1f}  {_interval(paired_difference(score, fixed[1])):27}"
                f"  {_interval(paired_difference(score, fixed[0])):21} {share:.2f}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", type=Path, default=Path("results/paper"))
    args = parser.parse_args()
    for env_id in ENVS:
        rules = [load_runs(args.results, env_id, m) for m in RULES]
        for key, live in sorted(load_runs(args.results, env_id, LIVE).items()):
            report(env_id, key, (rules[0][key], rules[1][key]), live)


if __name__ == "__main__":
    main()
