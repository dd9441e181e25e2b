"""What the paper grid costs on this machine, from the tasks it actually ran (`results/paper/costs.jsonl`).

Per task kind, env and executor: the median wall time per seed and, for training tasks, seed-updates per
second (an offline task = `policy.steps` updates per seed + its evaluation; a discriminate task =
`discriminator.steps` per seed). Then the projected wall time of the whole offline grid of `paper.yaml`
(main table: every method, every seed block) on `--workers` parallel tasks, for envs not yet measured from the
mean of those that were.

    .venv/bin/python benchmarks/grid_throughput.py [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
from collections import defaultdict
from pathlib import Path

from rail.config import load_params
from rail.grid.run import estimate_seconds, plan
from rail.grid.spec import load_paper
from rail.grid.store import ResultStore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    params, paper = load_params(), load_paper()
    store = ResultStore(Path(paper.results))
    costs = store.costs()
    groups: dict[tuple[str, str, str, str], list[dict]] = defaultdict(list)
    for c in costs:
        groups[(c["task"], c["env_id"], c["method"], c["executor"])].append(c)
    steps = {"offline": params.policy.steps, "discriminate": params.discriminator.steps}
    print("task          env             method        executor  n  s/seed  seed-updates/s")
    for (task, env, method, executor), rows in sorted(groups.items()):
        per_seed = statistics.median(r["seconds"] / max(r["seeds"], 1) for r in rows)
        rate = f"{steps[task] / per_seed:14.0f}" if task in steps else ""
        print(f"{task:<13} {env:<15} {method:<13} {executor:<8} {len(rows):>2} {per_seed:7.1f} {rate}")
    main_table = dataclasses.replace(
        paper,
        coverage=dataclasses.replace(paper.coverage, sets={}),
        discriminator_sizes=dataclasses.replace(paper.discriminator_sizes, expert_episodes=[]),
        online=dataclasses.replace(paper.online, methods=[]),
    )
    work = plan(main_table, params, ResultStore(Path("/nonexistent")))  # every task, as if nothing were done
    tasks = [t for t in work.tasks if t.name != "tsne"]
    total = sum(estimate_seconds(t, params, costs)[0] for t in tasks)
    print(
        f"\nThe offline grid's main table ({len(paper.envs)} envs x {len(paper.methods)} methods x "
        f"{len(paper.seeds)} seeds, {len(tasks)} tasks): {total / 3600:.1f} CPU-hours, "
        f"≈ {total / 3600 / args.workers:.1f} h on {args.workers} workers (envs or tasks not measured yet: "
        "a guess from the budget)"
    )


if __name__ == "__main__":
    main()
