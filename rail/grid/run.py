"""The grid's driver: works out which cells are missing, dispatches the tasks they need through an
executor (in-process or Ray), and stores each result as it arrives. Only the driver writes files.

Tasks: `prepare` (an env's demos + density, once per data set), `discriminate` (a method's discriminator on
a seed block, shared by every method weighted by it), `dynamics` (the models CCIL and the Kalman filters
take), then the cells: `offline` (train + evaluate), `online`, `tsne`, `demonstrator` (the expert agent
under the protocol). An online cell whose offline cell is stored has its policies from `train` (`offline`
without the evaluation): a node whose cache lacks them trains them again, and their scores are stored.
"""

from __future__ import annotations

import collections
import os
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rail.config import Params
from rail.errors import RailError
from rail.grid import tasks
from rail.grid.executor import Executor, Future
from rail.grid.spec import (
    Cell,
    DataSpec,
    PaperConfig,
    discriminator_cell,
    dynamics_cell,
    filter_dynamics_cell,
    offline_cell,
    paper_cells,
)
from rail.grid.store import ResultStore
from rail.methods.offline import needs_discriminator
from rail.methods.online import DEFAULT_START, start_method


@dataclass(frozen=True)
class Task:
    name: str  # prepare | discriminate | dynamics | offline | train | online | tsne | demonstrator (rail.grid.tasks)
    data: DataSpec
    cell: Cell | None = None  # the cell whose result this task's value is (none for prepare)
    deps: tuple[str | None, ...] = ()  # keys of the tasks whose values it takes, in its function's order
    # (None: an input this task goes without, passed as None)

    @property
    def key(self) -> str:
        return self.cell.key if self.cell else self.data.key

    @property
    def env_id(self) -> str:
        return self.data.env_id

    @property
    def method(self) -> str:
        return self.cell.method if self.cell else ""

    @property
    def seeds(self) -> int:
        return len(self.cell.seeds) if self.cell else 0

    @property
    def label(self) -> str:
        return self.cell.label.split(" ", 1)[1] if self.cell else f"{self.env_id} {self.data.name}".strip()


@dataclass
class Plan:
    """The tasks that computing `missing` takes, in dependency order."""

    cells: list[Cell]
    missing: list[Cell]
    tasks: list[Task] = field(default_factory=list)

    @property
    def feeds(self) -> set[str]:
        """The keys of the tasks whose values other tasks take (the models `tasks.cached` keeps)."""
        return {d for task in self.tasks for d in task.deps if d}


def keeps_model(task: Task, feeds: set[str]) -> bool:
    """Whether `task` computes a model that tasks in `feeds` take, which `tasks.cached` keeps on the node."""
    return task.cell is not None and task.key in feeds


def in_node_cache(task: Task, feeds: set[str], cache: str) -> bool:
    """Whether this node's cache holds `task`'s value (a data set, or a kept model), so that running it costs
    only a read."""
    if task.cell is None:
        return tasks.data_path(cache, task.data).exists()
    return keeps_model(task, feeds) and any(
        p.exists() for p in tasks.model_paths(cache, task.name, task.cell)
    )


def plan(paper: PaperConfig, params: Params, store: ResultStore) -> Plan:
    cells = paper_cells(paper, params)
    result = Plan(cells, [c for c in cells if not store.has(c)])
    seen: set[str] = set()

    def need(task: Task) -> None:
        if task.key not in seen:
            seen.add(task.key)
            result.tasks.append(task)

    def need_offline(cell: Cell) -> None:
        """An offline cell's task and what it needs: its discriminator and dynamics models, if any. A cell
        stored already is trained again without its evaluation, for the online cells starting from it."""
        disc = _discriminator_of(cell, params)
        dynamics = dynamics_cell(params, cell.data, cell.method, cell.seeds)
        filtering = filter_dynamics_cell(params, cell.data, cell.method, cell.seeds)
        upstreams = ((disc, "discriminate"), (dynamics, "dynamics"), (filtering, "dynamics"))
        for upstream, name in upstreams:
            if upstream is not None:
                need(Task(name, cell.data, upstream, (cell.data.key,)))
        keys = tuple(upstream.key if upstream else None for upstream, _ in upstreams)
        name = "train" if store.has(cell) else "offline"
        need(Task(name, cell.data, cell, (cell.data.key, *keys)))

    for cell in result.missing:
        data = cell.data.key
        need(Task("prepare", cell.data))
        if cell.kind == "offline":
            need_offline(cell)
        elif cell.kind == "online":  # its policies: their offline cell's, trained again where it is stored
            start, disc = _offline_start(cell, params), _discriminator_of(cell, params)
            need_offline(start)
            need(Task("discriminate", cell.data, disc, (data,)))  # RAIL's, whatever the policy
            need(Task("online", cell.data, cell, (data, disc.key, start.key)))  # type: ignore[union-attr]
        elif cell.kind == "discriminator":
            need(Task("discriminate", cell.data, cell, (data,)))
        else:
            need(Task(cell.kind, cell.data, cell, (data,)))
    orphans = {d for t in result.tasks for d in t.deps if d} - seen
    assert not orphans, f"tasks take the values of {orphans}, which no task computes"
    return result


def _offline_start(cell: Cell, params: Params) -> Cell:
    return offline_cell(params, cell.data, start_method(cell.method), cell.seeds)


def _discriminator_of(cell: Cell, params: Params) -> Cell | None:
    """The discriminator cell a cell needs (itself, for a discriminator cell)."""
    if cell.kind == "discriminator":
        return cell
    method = {"offline": cell.method, "online": DEFAULT_START}.get(cell.kind)
    name = needs_discriminator(method) if method else None
    return None if name is None else discriminator_cell(params, cell.data, name, cell.seeds)


@dataclass
class Pace:
    """How fast this node runs against the plan's estimates (other machines' costs), over the tasks it measured
    so far, and so the time left."""

    measured: float = 0.0
    estimated: float = 0.0

    def record(self, seconds: float, estimate: float) -> None:
        self.measured += seconds
        self.estimated += estimate

    @property
    def ratio(self) -> float:
        return self.measured / self.estimated if self.estimated > 0 else 1.0

    def left(self, estimates: list[float], slots: int) -> str:
        """The time left for tasks of these estimates, on `slots` slots at this node's pace."""
        seconds = self.ratio * sum(estimates) / max(slots, 1)
        left = f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"
        return f"≈ {left} left at this node's pace, {self.ratio:.1f}× the estimates"


def run_grid(
    paper: PaperConfig,
    params: Params,
    executor: Executor,
    *,
    threads: int = 1,
    root: Path | None = None,
    log: Callable[[str], None] = print,
) -> Plan:
    """Compute every missing cell; each result is stored the moment it arrives, so an interrupted grid
    resumes where it stopped."""
    store = ResultStore(Path(paper.results))
    work = plan(paper, params, store)
    root_dir = str((root or Path.cwd()).resolve())
    log(
        f"paper grid: {len(work.cells)} cells, {len(work.cells) - len(work.missing)} done, "
        f"{len(work.missing)} to compute in {len(work.tasks)} tasks on the {executor.name} executor"
    )
    costs, feeds = store.costs(), work.feeds
    estimate = {  # what a task served by this node's cache costs is a read
        task.key: 0.0 if in_node_cache(task, feeds, paper.cache) else estimate_seconds(task, params, costs)[0]
        for task in work.tasks
    }
    pace = Pace()
    done: dict[str, Future] = {}  # key -> the finished task's future (its value feeds its dependants)
    failed: dict[str, str] = {}
    queue, running = list(work.tasks), {}
    failures, finished = [], 0
    while queue or running:
        # start, in plan order, every task whose inputs are ready, while there are free slots
        for task in list(queue):
            if any(d in failed for d in task.deps if d):
                queue.remove(task)
                failed[task.key] = failed[next(d for d in task.deps if d in failed)]  # type: ignore[index]
                failures.append(f"{task.name} {task.label}: needs a task that failed")
            elif len(running) < executor.slots and all(d in done for d in task.deps if d):
                queue.remove(task)
                payload = (task.cell,) if task.cell is not None else (task.data, paper.cache)
                args = (*payload, *(done[d] if d else None for d in task.deps))
                fn = getattr(tasks, task.name)
                if keeps_model(task, feeds):
                    fn, args = tasks.cached, (paper.cache, task.name, *args)
                future = executor.submit(tasks.timed, root_dir, threads, fn, *args, num_cpus=threads)
                running[id(future)] = (future, task)
        if not running:
            break
        future, timed = next(executor.as_completed([f for f, _ in running.values()]))
        _, task = running.pop(id(future))
        finished += 1
        line = f"[{finished}/{len(work.tasks)}] {task.name} {task.label}"
        output = timed.value
        if output is None:
            failed[task.key] = timed.error
            failures.append(f"{task.name} {task.label}: {timed.error}")
            log(f"{line} failed: {timed.error}")
            continue
        done[task.key] = future
        hit = output.timing.get("cached", False)
        if not hit:  # a cache hit's seconds say nothing about the task's cost
            store.record_cost(task, timed.seconds, executor.name, output.timing, timed.node, timed.cpu)
            pace.record(timed.seconds, estimate[task.key])
        if task.name == "prepare":
            store.save_data(task.data, output.stored, timed.cpu)
        elif task.cell is not None and not store.has(task.cell):
            line += f" -> {store.save(task.cell, output.stored, timed.cpu)}"
        took = "from this node's cache" if hit else f"{timed.seconds:.0f} s"
        left = [estimate[t.key] for t in (*queue, *(t for _, t in running.values()))]
        log(f"{line} ({took})" + (f"; {pace.left(left, executor.slots)}" if left and pace.estimated else ""))
    if failures:
        raise RailError(
            f"{len(failures)} of {len(work.tasks)} tasks failed (every other result is stored; fix and rerun "
            "`rail paper` to compute what is missing):\n  " + "\n  ".join(dict.fromkeys(failures))
        )
    return work


# Wall time per task when none was measured yet: from the budget and this machine's rates (README).
GUESS_UPDATES_PER_S = {"policy": 430.0, "discriminator": 500.0}
GUESS_SECONDS = {
    "prepare": 300.0,
    "tsne": 30.0,
    "demonstrator": 120.0,
    "evaluate_per_seed": 6.0,
    "online_per_seed": 30.0,
    "dynamics_per_seed": 120.0,
}


def median_costs(costs: list[dict[str, Any]], task_name: str) -> dict[tuple[str, str], float]:
    """(method, env) -> the median measured seconds per seed of the tasks named `task_name`."""
    per_seed: dict[tuple[str, str], list[float]] = collections.defaultdict(list)
    for c in costs:
        if c["task"] == task_name:
            per_seed[c["method"], c["env_id"]].append(c["seconds"] / max(c["seeds"], 1))
    return {key: statistics.median(values) for key, values in per_seed.items()}


def env_cost_ratio(measured: dict[tuple[str, str], float], env_id: str, other: str) -> float:
    """How many times dearer a task is on `env_id` than on `other`: the median ratio over the methods measured
    on both (1 where none is). An env's episode length and dims scale every method's cost alike, e.g. a
    HalfCheetah episode never ends early, so its online runs cost ≈ 4× Hopper's, whose noisy episodes fall."""
    ratios = [
        measured[method, env_id] / measured[method, other]
        for method, env in measured
        if env == other and (method, env_id) in measured and measured[method, other] > 0
    ]
    return statistics.median(ratios) if ratios else 1.0


def estimate_seconds(task: Task, params: Params, costs: list[dict[str, Any]]) -> tuple[float, str]:
    """(seconds, source): the median measured cost per seed of the same task and method on the same env
    ("measured"), else on each other env scaled by `env_cost_ratio` ("other envs": a method's cost is mostly
    its own updates, which the budget's one rate for every method misjudges up to 10×, e.g. DWBC's), else from
    the budget."""
    measured, seeds = median_costs(costs, task.name), max(task.seeds, 1)
    if task.name == "train" and (task.method, task.env_id) not in measured:
        measured = median_costs(costs, "offline")  # none yet: its offline task's, which also evaluates
    if (task.method, task.env_id) in measured:
        return measured[task.method, task.env_id] * seeds, "measured"
    elsewhere = [
        seconds * env_cost_ratio(measured, task.env_id, env)
        for (method, env), seconds in measured.items()
        if method == task.method
    ]
    if elsewhere:
        return statistics.median(elsewhere) * seeds, "other envs"
    if task.name in ("offline", "train"):
        per_seed = params.policy.steps / GUESS_UPDATES_PER_S["policy"] + GUESS_SECONDS["evaluate_per_seed"]
        return per_seed * task.seeds, "budget"
    if task.name == "discriminate":
        return params.discriminator.steps / GUESS_UPDATES_PER_S["discriminator"] * task.seeds, "budget"
    if task.name in ("online", "dynamics"):
        return GUESS_SECONDS[f"{task.name}_per_seed"] * task.seeds, "budget"
    return GUESS_SECONDS[task.name], "budget"


PLAN_ROWS = 12  # (env, task, method) rows `--plan` lists


def plan_text(work: Plan, params: Params, store: ResultStore, workers: int, cache: str) -> str:
    """`rail paper --plan`: done / missing cells per kind and env, and the estimated time of the rest (a task
    whose value is in this node's cache `cache` costs nothing)."""
    costs, feeds = store.costs(), work.feeds
    lines = ["kind           env              done  missing"]
    groups: dict[tuple[str, str], list[int]] = {}
    missing = {c.key for c in work.missing}
    for c in work.cells:
        counts = groups.setdefault((c.kind, c.data.env_id), [0, 0])
        counts[c.key in missing] += 1
    lines += [f"{k:<14} {e:<16} {d:>4}  {m:>7}" for (k, e), (d, m) in groups.items()]
    total, sources = 0.0, collections.Counter()
    left_by: dict[tuple[str, str], list[float]] = {}  # (env, "task method") -> [tasks, seconds]
    for task in work.tasks:
        if in_node_cache(task, feeds, cache):
            sources["cached"] += 1
            continue
        seconds, source = estimate_seconds(task, params, costs)
        total += seconds
        sources[source] += 1
        left = left_by.setdefault((task.env_id, f"{task.name} {task.method}".strip()), [0, 0.0])
        left[0] += 1
        left[1] += seconds
    if left_by:  # what to choose the next sitting's subset from, dearest first
        rows = sorted(left_by.items(), key=lambda kv: -kv[1][1])
        lines.append("the dearest left, by env, task and method:")
        lines += [
            f"  {e:<16} {m:<34} {n:>4} task(s) {s / 3600:5.1f} CPU-h" for (e, m), (n, s) in rows[:PLAN_ROWS]
        ]
        if len(rows) > PLAN_ROWS:
            rest = sum(s for _, (_, s) in rows[PLAN_ROWS:])
            lines.append(f"  and {len(rows) - PLAN_ROWS} more, {rest / 3600:.1f} CPU-h")
    lines.append(
        f"{len(work.cells) - len(work.missing)} / {len(work.cells)} cells done; the rest is {len(work.tasks)} "
        f"tasks ≈ {total / 3600:.1f} CPU-hours, ≈ {total / 3600 / workers:.1f} h on {workers} worker{'s' * (workers != 1)} "
        f"(estimated from {len(costs)} measured costs: {sources['measured']} task(s) of the same env and method, "
        f"{sources['other envs']} of the method on other envs, {sources['budget']} from the budget"
        + (f"; {sources['cached']} read from this node's cache" if sources["cached"] else "")
        + ")"
    )
    return "\n".join(lines)


def default_workers() -> int:
    return os.cpu_count() or 1
