"""`rail paper`: fill the paper grid's missing cells through an executor, then write `reports/paper.md`."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from rail.config import Params
from rail.errors import RailError
from rail.grid.executor import make_executor
from rail.grid.report import write_paper_report
from rail.grid.run import default_workers, plan, plan_text, run_grid
from rail.grid.spec import PaperConfig, load_paper
from rail.grid.store import ResultStore


def run_paper(
    params: Params,
    paper_path: str,
    *,
    executor: str,
    envs: list[str] | None,
    methods: list[str] | None,
    workers: int | None = None,
    plan_only: bool,
    report_only: bool,
) -> str:
    start = time.monotonic()
    paper = load_paper(paper_path)
    todo = _restrict(paper, paper_path, envs, methods)
    store = ResultStore(Path(paper.results))
    if workers is not None and workers < 1:
        raise RailError(f"--workers {workers}: must be at least 1")
    workers = workers or default_workers()
    if plan_only:
        return plan_text(plan(todo, params, store), params, store, workers, todo.cache)
    computed = 0
    if not report_only:
        runner = make_executor(executor, num_cpus=workers)  # type: ignore[arg-type]
        try:
            threads = workers if runner.name == "local" else 1  # Ray runs one 1-CPU task per core
            computed = len(run_grid(todo, params, runner, threads=threads).missing)
        finally:
            runner.close()
    # the report is always the whole grid's (its stored cells), whatever subset this call computed
    written = write_paper_report(paper, params, Path("reports"), Path("metrics") / "paper")
    return (
        f"paper: {computed} cell(s) computed on the {executor} executor | "
        f"{time.monotonic() - start:.0f} s -> {written}"
    )


def _restrict(
    paper: PaperConfig, paper_path: str, envs: list[str] | None, methods: list[str] | None
) -> PaperConfig:
    """The subset of the grid that --envs / --methods ask to compute; the reference row is always kept."""
    if envs:
        unknown = sorted(set(envs) - set(paper.envs))
        if unknown:
            raise RailError(f"--envs {unknown[0]}: not in {paper_path} field 'envs' {paper.envs}")
        paper = dataclasses.replace(paper, envs=[e for e in paper.envs if e in envs])
    if methods:
        unknown = sorted(set(methods) - set(paper.methods))
        if unknown:
            raise RailError(f"--methods {unknown[0]}: not in {paper_path} field 'methods' {paper.methods}")
        keep = {*methods, paper.reference}  # every difference is taken to it
        ablations = {m: [v for v in vs if v in keep] for m, vs in paper.ablations.items() if m in keep}
        paper = dataclasses.replace(
            paper,
            methods=[m for m in paper.methods if m in keep],
            ablations={m: vs for m, vs in ablations.items() if vs},
        )
    return paper
