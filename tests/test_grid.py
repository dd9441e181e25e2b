"""The paper grid: cells keyed by their resolved configuration, resumption, the report from stored cells."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from rail.config import DensityConfig, DiscriminatorConfig, EvaluateConfig, Params, PolicyConfig, ZooConfig
from rail.errors import RailError
from rail.grid.executor import LocalExecutor
from rail.grid.report import FarCell, Grid, data_section, far_lines, write_paper_report
from rail.grid.run import Pace, Plan, estimate_seconds, plan, plan_text, run_grid
from rail.grid.spec import PaperConfig, data_spec, load_paper, paper_cells
from rail.grid.store import ResultStore
from tests.conftest import REPO, tiny_demos


def tiny_params(agents_dir: Path | str = "../shared/agents") -> Params:
    return Params(
        envs=["Hopper-v5"],
        demos=tiny_demos(
            zoo=ZooConfig(agents_dir=str(agents_dir), probe_episodes=1),
            supplementary_transitions={"medium-expert": 600, "medium": 0, "medium-replay": 0, "random": 600},
        ),
        density=DensityConfig(components=[2], helper_steps=20, max_fit_states=1000),
        discriminator=DiscriminatorConfig(steps=30, lambda_warm_steps=10, log_every=10),
        policy=PolicyConfig(steps=30, log_every=10, hidden=[32, 32]),
        evaluate=EvaluateConfig(episodes=1, sigmas=[0.0, 0.05, 0.2]),  # the coverage tables are at 0.05, 0.2
        online=dataclasses.replace(Params().online, methods=[], episodes=2),
        # BI admits from the first judged step (no warm-up, every state novel) and updates on each admission
        online_methods={
            "bi": {"novelty_threshold": 1.0, "horizon": 2, "warmup": 0, "update_every": 1},
            "gail": {"n_steps": 8, "batch_size": 4, "disc_batch_size": 4},  # an update per 8 steps
        },
    )


def tiny_paper(results: Path) -> PaperConfig:
    return PaperConfig(
        envs=["Hopper-v5"],
        seeds=[0, 1, 2, 3],
        seeds_per_cell=2,
        methods=["bc-expert", "rail"],
        coverage=dataclasses.replace(PaperConfig().coverage, sets={"ME": ["medium-expert"]}),
        discriminator_sizes=dataclasses.replace(
            PaperConfig().discriminator_sizes, expert_episodes=[3], methods=["rail"], seeds=[0]
        ),
        tsne=dataclasses.replace(PaperConfig().tsne, states_per_side=30, perplexity=5.0),
        online=dataclasses.replace(
            PaperConfig().online, methods=["rail", "frozen", "bi", "gail"], sigmas=[0.1]
        ),
        results=str(results),
        cache=str(results.with_name(f"{results.name}-cache")),
    )


def test_cells_are_keyed_by_their_resolved_configuration() -> None:
    params, paper = tiny_params(), tiny_paper(Path("r"))
    cells = paper_cells(paper, params)
    keys = [c.key for c in cells]
    assert len(set(keys)) == len(keys)
    # 2 methods x 2 blocks, the coverage set x 2 blocks; rail's discriminator x 2 blocks + the size cell;
    # t-SNE; 4 online methods x 2 blocks x 2 noise spaces; the demonstrator
    kinds = ("offline", "discriminator", "tsne", "online", "demonstrator")
    assert [sum(c.kind == k for c in cells) for k in kinds] == [6, 3, 1, 16, 1]
    assert paper_cells(paper, params)[0].key == cells[0].key  # stable
    changed = dataclasses.replace(params, policy=dataclasses.replace(params.policy, lr=1e-3))
    moved = {c.key for c in paper_cells(paper, changed)}
    # a policy setting moves the offline cells and the online ones (they start from rail's policy)
    assert {c.key for c in cells if c.kind in ("offline", "online")}.isdisjoint(moved)
    assert {c.key for c in cells if c.kind in ("discriminator", "tsne", "demonstrator")} <= moved  # no other
    # the executor, threads and machine enter no key: keys are pure functions of the configuration
    full = dataclasses.replace(paper.coverage, sets={"all": ["medium-expert", "random"]})
    with_full = paper_cells(dataclasses.replace(paper, coverage=full), params)
    assert len(with_full) == len(cells) - 2  # the full set is the main grid's data: the same cells


def test_a_method_whose_cells_are_too_long_stacks_fewer_seeds_on_its_env_alone() -> None:
    params, paper = tiny_params(), tiny_paper(Path("r"))
    smaller = dataclasses.replace(paper, seeds_per_cell_of={"Hopper-v5": {"rail": 1}})
    offline = [c for c in paper_cells(smaller, params) if c.kind == "offline" and not c.data.name]
    assert sorted((c.method, c.seeds) for c in offline) == [
        ("bc-expert", (0, 1)),
        ("bc-expert", (2, 3)),
        ("rail", (0,)),
        ("rail", (1,)),
        ("rail", (2,)),
        ("rail", (3,)),
    ]
    # every other cell (coverage, discriminators, online) keeps its blocks
    others = {c.key for c in paper_cells(paper, params) if c.kind != "offline" or c.data.name}
    assert others == {c.key for c in paper_cells(smaller, params) if c.kind != "offline" or c.data.name}


def test_paper_yaml_is_checked(tmp_path: Path) -> None:
    bad = tmp_path / "paper.yaml"
    bad.write_text("methods: [bc-expert, nope]\n")
    with pytest.raises(RailError, match=r"paper.yaml: field 'methods': unknown method 'nope'"):
        load_paper(bad)
    bad.write_text("seeds_per_cell: 0\n")
    with pytest.raises(RailError, match="seeds_per_cell"):
        load_paper(bad)
    bad.write_text("seeds_per_cell_of: {Ant-v5: {stable-bc: 0}}\n")
    with pytest.raises(RailError, match=r"field 'seeds_per_cell_of': Ant-v5 stable-bc: must be >= 1"):
        load_paper(bad)
    bad.write_text("methods: [bc-expert, rail]\nablations: {rail: [ccil]}\n")
    with pytest.raises(RailError, match=r"field 'ablations': 'ccil' is not one of methods"):
        load_paper(bad)
    assert load_paper("paper.yaml").seeds == list(range(10))


def test_a_task_never_run_on_its_env_is_estimated_from_its_method_on_the_other_envs_scaled(
    tmp_path: Path,
) -> None:
    params, paper = tiny_params(), tiny_paper(tmp_path / "results")
    work = plan(paper, params, ResultStore(Path(paper.results)))
    task = next(t for t in work.tasks if t.name == "offline")
    other = "Walker2d-v5" if task.env_id != "Walker2d-v5" else "Hopper-v5"

    def cost(env_id: str, method: str, seconds: float) -> dict:
        return {"task": "offline", "env_id": env_id, "method": method, "seconds": seconds, "seeds": 2}

    here = [cost(task.env_id, task.method, 10.0), cost(other, task.method, 1000.0)]
    assert estimate_seconds(task, params, here) == (5.0 * task.seeds, "measured")
    elsewhere = [
        cost(other, task.method, 100.0),
        cost(other, task.method, 300.0),
        cost(task.env_id, "x", 1.0),
    ]
    assert estimate_seconds(task, params, elsewhere) == (100.0 * task.seeds, "other envs")
    # a method measured on both envs says this env costs a quarter of the other: the estimate follows
    scaled = [*elsewhere, cost(other, "x", 4.0)]
    assert estimate_seconds(task, params, scaled) == (25.0 * task.seeds, "other envs")
    assert estimate_seconds(task, params, [cost(task.env_id, "x", 1.0)])[1] == "budget"


def test_the_time_left_follows_this_nodes_pace_against_the_estimates() -> None:
    pace = Pace()
    assert pace.ratio == 1.0  # nothing measured yet: the estimates as they are
    pace.record(300.0, 100.0)
    pace.record(100.0, 100.0)  # 400 s measured where 200 s were estimated
    assert pace.ratio == 2.0
    assert (
        pace.left([3600.0, 1800.0, 1800.0], slots=2) == "≈ 2.0 h left at this node's pace, 2.0× the estimates"
    )
    assert pace.left([600.0], slots=2) == "≈ 10 min left at this node's pace, 2.0× the estimates"


@pytest.fixture(scope="module")
def computed_grid(agents_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Plan]:
    """The tiny grid run once in-process (its results and its cache under one folder), and its plan: the
    interrupted grid resumes a copy of it, the Ray cluster's run must equal it."""
    root = tmp_path_factory.mktemp("grid")
    return root, run_grid(
        tiny_paper(root / "results"), tiny_params(agents_dir), LocalExecutor(), threads=1, log=lambda _: None
    )


def _copy_of(computed: Path, root: Path, agents_dir: Path) -> tuple[Params, PaperConfig, ResultStore]:
    """The computed tiny grid copied under `root` (results and node cache), with its params, paper and store."""
    shutil.copytree(computed, root, dirs_exist_ok=True)
    paper = tiny_paper(root / "results")
    return tiny_params(agents_dir), paper, ResultStore(Path(paper.results))


def _task_names(lines: list[str]) -> list[str]:
    """The task of each `[i/n] task …` line a grid run logged after its header."""
    return [line.split("]")[1].split()[0] for line in lines[1:]]


@pytest.mark.agents
def test_a_lost_online_cell_trains_its_stored_offline_policies_again_without_evaluating_them(
    agents_dir: Path, computed_grid: tuple[Path, Plan], tmp_path: Path
) -> None:
    computed, first = computed_grid
    params, paper, store = _copy_of(computed, tmp_path, agents_dir)
    lost = next(c for c in first.cells if c.kind == "online" and c.method == "frozen")
    start = next(
        c for c in first.cells if c.kind == "offline" and c.method == "rail" and c.seeds == lost.seeds
    )
    files = {c.key: store.path(c).read_bytes() for c in (lost, start)}
    store.path(lost).unlink()
    shutil.rmtree(Path(paper.cache) / "models")  # a node that never trained them (the data set stays)
    lines: list[str] = []
    run_grid(paper, params, LocalExecutor(), log=lines.append)
    names = _task_names(lines)
    assert sorted(names) == ["discriminate", "online", "prepare", "train"]
    assert (
        store.path(lost).read_bytes() == files[lost.key]
    )  # the same policies: the same runs, on one machine
    assert store.path(start).read_bytes() == files[start.key]  # the stored scores stay as they were
    assert [c["method"] for c in store.costs() if c["task"] == "train"] == ["rail"]
    models = Path(paper.cache) / "models"
    assert (models / f"{start.key}.train.pt").exists() and not (models / f"{start.key}.pt").exists()
    store.path(start).unlink()  # now the offline cell is lost: `train`'s file lacks its evaluation
    lines.clear()
    run_grid(paper, params, LocalExecutor(), log=lines.append)
    assert _task_names(lines) == ["prepare", "discriminate", "offline"]
    assert "(from this node's cache)" not in lines[3]
    assert store.path(start).read_bytes() == files[start.key]


@pytest.mark.agents
def test_an_interrupted_grid_computes_only_the_missing_cells(
    agents_dir: Path, computed_grid: tuple[Path, Plan], tmp_path: Path
) -> None:
    computed, first = computed_grid
    params, paper, store = _copy_of(computed, tmp_path, agents_dir)
    assert len(first.missing) == len(first.cells) == 27
    files = {c.key: store.path(c).read_bytes() for c in first.cells}
    builds = sum(c["task"] == "prepare" for c in store.costs())
    lost = next(c for c in first.cells if c.kind == "offline" and c.method == "rail")
    store.path(lost).unlink()  # as if the grid had stopped before this cell
    text = plan_text(plan(paper, params, store), params, store, workers=2, cache=paper.cache)
    assert "26 / 27 cells done; the rest is 3 tasks" in text
    # what is left to compute: the lost cell's training; its data set and discriminator are this node's cache's
    left = text.split("the dearest left, by env, task and method:\n")[1].splitlines()[:-1]
    assert [line.split()[:3] for line in left] == [[lost.data.env_id, "offline", "rail"]]
    assert text.endswith("; 2 read from this node's cache)")
    lines: list[str] = []
    second = run_grid(paper, params, LocalExecutor(), log=lines.append)
    assert [c.key for c in second.missing] == [lost.key]
    # the cell and what it needs: its data set and its discriminator, nothing else
    assert _task_names(lines) == ["prepare", "discriminate", "offline"]
    # the data set and the discriminator were kept in this node's cache by the first run: not built again
    assert all(line.endswith("(from this node's cache)") for line in lines[1:3])
    assert "(from this node's cache)" not in lines[3]
    assert store.path(lost).read_bytes() == files[lost.key]  # the same bytes again, on one machine
    assert not run_grid(paper, params, LocalExecutor(), log=lambda _: None).missing
    costs = store.costs()
    assert sum(c["task"] == "prepare" for c in costs) == builds  # a cache hit measures no build
    assert {c["task"] for c in costs} == {
        "prepare",
        "discriminate",
        "offline",
        "tsne",
        "online",
        "demonstrator",
    }
    assert all("seconds" not in json.loads(b)["result"] for b in files.values())  # timings stay out

    reports = tmp_path / "reports"
    write_paper_report(paper, params, reports, tmp_path / "metrics")
    text = (reports / "paper.md").read_text()
    assert "## Headline: offline table, `raw` noise" in text and "## Coverage" in text
    # every online run (4 methods × 4 seeds) started from the weights its offline cell evaluated
    assert text.count("Deployed weights: 16 of 16 online runs recording them started from") == 2
    assert "## Online phase, `std` noise" in text and "Seed-paired differences between every two" in text
    assert (reports / "paper" / "tsne.png").stat().st_size > 10_000
    metrics = json.loads((tmp_path / "metrics" / "offline.json").read_text())
    cell = metrics["raw"]["Hopper-v5"]["rail"]["sigma=0.2"]
    assert (
        len(cell["per_seed"]) == 4 and cell["score"]["low"] <= cell["score"]["mean"] <= cell["score"]["high"]
    )
    assert "delta_to_bc-expert" in cell
    expert = metrics["raw"]["Hopper-v5"]["demonstrator"]["sigma=0.0"]["score"]  # one episode: a point
    assert expert["low"] == expert["mean"] == expert["high"] and "| demonstrator |" in text
    online_metrics = json.loads((tmp_path / "metrics" / "online.json").read_text())
    assert set(online_metrics) == {"raw", "std"}
    online = online_metrics["raw"]["Hopper-v5"]
    assert (
        set(online) == {"rail", "frozen", "bi", "gail"} and len(online["gail"]["sigma=0.1"]["per_seed"]) == 4
    )
    assert online["frozen"]["sigma=0.1"]["updates_per_run"] == 0  # frozen never updates
    assert (
        online["bi"]["sigma=0.1"]["updates_per_run"] > 0
        and online["gail"]["sigma=0.1"]["updates_per_run"] > 0
    )
    coverage = json.loads((tmp_path / "metrics" / "coverage.json").read_text())
    assert len(coverage["raw"]["Hopper-v5"]["ME"]["sigma=0.05"]["per_seed"]) == 4
    figure = reports / "paper" / "discriminator.png"
    assert figure.exists() and "| Hopper-v5 | 3 (" in text  # the figure's numbers, D_E = 3 episodes
    sizes = dataclasses.replace(paper.discriminator_sizes, expert_episodes=[])  # a grid without that figure
    write_paper_report(dataclasses.replace(paper, discriminator_sizes=sizes), params, reports, tmp_path / "m")
    assert not figure.exists() and "## Regulariser" in (reports / "paper.md").read_text()
    assert "## Ablations" not in text  # none asked for
    ablated = dataclasses.replace(paper, ablations={"rail": ["bc-expert"]})
    write_paper_report(ablated, params, reports, tmp_path / "m")
    ablations = (reports / "paper.md").read_text().split("## Ablations, `raw` noise")[1].split("##")[0]
    rows = [line for line in ablations.splitlines() if line.startswith("| Hopper-v5 |")]
    assert "| rail − bc-expert |" in ablations and len(rows) == 3  # one row per σ of the protocol
    delta = metrics["raw"]["Hopper-v5"]["rail"]["sigma=0.2"]["delta_to_bc-expert"]
    assert f"{delta['mean']:+.1f}" in rows[-1]  # the same seed-paired difference as the main table's


@pytest.mark.agents
def test_the_grid_on_a_two_node_ray_cluster_equals_the_in_process_run(
    agents_dir: Path,
    computed_grid: tuple[Path, Plan],
    tmp_path: Path,
    ray_cluster: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from rail.grid.executor import RayExecutor

    local, remote = ResultStore(computed_grid[0] / "results"), ResultStore(tmp_path / "ray")
    monkeypatch.setenv("RAY_ADDRESS", ray_cluster)
    executor = RayExecutor()
    try:
        work = run_grid(
            tiny_paper(tmp_path / "ray"), tiny_params(agents_dir), executor, threads=1, log=lambda _: None
        )
    finally:
        executor.close()
    for cell in work.cells:  # every cell, byte for byte (the same machine, one thread per task)
        assert remote.path(cell).read_bytes() == local.path(cell).read_bytes(), cell.label
    costs = remote.costs()
    assert {c["executor"] for c in costs} == {"ray"}
    assert len({c["node"] for c in costs}) == 2  # the tasks ran on both nodes


@pytest.mark.agents
def test_a_failing_cell_stops_neither_the_grid_nor_loses_what_finished(
    agents_dir: Path, tmp_path: Path
) -> None:
    params = tiny_params(agents_dir)
    params = dataclasses.replace(params, policy=dataclasses.replace(params.policy, filter_d=0.999))
    paper = dataclasses.replace(
        tiny_paper(tmp_path / "results"),
        seeds=[0],
        methods=["bc-expert", "rail-filter"],  # d <= 0.99 < filter_d: rail-filter's rows are all rejected
        coverage=dataclasses.replace(PaperConfig().coverage, sets={}),
        discriminator_sizes=dataclasses.replace(PaperConfig().discriminator_sizes, expert_episodes=[]),
        online=dataclasses.replace(PaperConfig().online, methods=[]),
    )
    lines: list[str] = []
    with pytest.raises(RailError, match=r"(?s)1 of 6 tasks failed.*rail-filter.*lower it"):
        run_grid(paper, params, LocalExecutor(), log=lines.append)
    store = ResultStore(Path(paper.results))
    done = {c.method or c.kind for c in paper_cells(paper, params) if store.has(c)}
    # every cell but the failed one (rail: its discriminator)
    assert done == {"bc-expert", "rail", "tsne", "demonstrator"}
    assert any("offline Hopper-v5 rail-filter seeds 0-0 failed" in line for line in lines)
    assert "left at this node's pace" in lines[1]  # after the first measured task, while others are left


def test_rail_paper_plan_and_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rail.cli import main

    paper = tmp_path / "paper.yaml"
    paper.write_text(f"envs: [Hopper-v5]\nseeds: [0, 1]\nresults: {tmp_path / 'results'}\n")
    assert main(["paper", "--paper", str(paper), "--plan"]) == 0
    out = capsys.readouterr().out
    assert (
        "offline        Hopper-v5           0        8" in out and "0 / " in out
    )  # 5 methods + 3 coverage sets
    assert main(["paper", "--paper", str(paper), "--plan", "--envs", "Ant-v5"]) == 2
    assert "--envs Ant-v5: not in" in capsys.readouterr().err
    assert main(["paper", "--paper", str(paper), "--plan", "--methods", "bc-expert"]) == 0
    assert "offline        Hopper-v5           0        5" in capsys.readouterr().out  # + 4 coverage sets
    assert main(["paper", "--paper", str(paper), "--plan", "--methods", "bc-expert,gail"]) == 2
    assert "--methods gail: not in" in capsys.readouterr().err
    paper.write_text("seeds: [0, 0]\n")
    assert main(["paper", "--paper", str(paper), "--plan"]) == 2
    assert "paper.yaml: field 'seeds': must list distinct seeds" in capsys.readouterr().err


def test_paper_subsets_keep_the_reference_row_and_refuse_unknown_names(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from rail.config import load_params
    from rail.stages.paper import run_paper

    monkeypatch.chdir(REPO)  # paper.yaml's paths are the checkout's
    params = load_params(REPO / "params.yaml")
    kw = dict(executor="local", plan_only=True, report_only=False)
    text = run_paper(params, str(REPO / "paper.yaml"), envs=["Hopper-v5"], methods=["ccil"], **kw)
    assert "Hopper-v5" in text and "Walker2d-v5" not in text  # only that env's cells are planned
    with pytest.raises(RailError, match="--methods nope: not in"):
        run_paper(params, str(REPO / "paper.yaml"), envs=None, methods=["nope"], **kw)
    assert "h on 1 worker (" in run_paper(
        params, str(REPO / "paper.yaml"), envs=None, methods=None, workers=1, **kw
    )
    with pytest.raises(RailError, match="--workers 0: must be at least 1"):
        run_paper(params, str(REPO / "paper.yaml"), envs=None, methods=None, workers=0, **kw)


def test_cells_far_from_the_paper_are_listed_per_env_with_each_methods_sigmas_together() -> None:
    cells = [
        FarCell("Hopper-v5", "rail", 0.0, 64.8, 94.5),
        FarCell("Ant-v5", "ccil", 0.1, 59.7, 29.8),
        FarCell("Hopper-v5", "ccil", 0.2, 9.5, 53.7),
        FarCell("Hopper-v5", "rail", 0.05, 26.4, 85.3),
    ]
    assert far_lines(cells) == [
        "Hopper-v5: rail σ = 0 / 0.05: 64.8 / 26.4 vs 94.5 / 85.3; ccil σ = 0.2: 9.5 vs 53.7",
        "Ant-v5: ccil σ = 0.1: 59.7 vs 29.8",
    ]


def test_a_data_set_rebuilt_on_another_cpu_keeps_its_first_summary_and_lists_the_rebuild(
    tmp_path: Path,
) -> None:
    params = tiny_params()
    spec = data_spec(params, "Hopper-v5")
    store = ResultStore(tmp_path)

    def summary(score: float, probe: float = 1.0) -> dict:
        tier = {"transitions": 100, "d4rl_score": score, "episodes": 1}
        roles = {"expert": "tqc", "probe_returns": {"tqc": probe}}
        return {"tiers": {"expert": tier}, "roles": roles, "gmm": {"expert": 2, "supp": 2}}

    store.save_data(spec, summary(90.0), "One CPU")
    store.save_data(spec, summary(90.0), "Other CPU")  # the same build again: nothing to add
    assert "rebuilds" not in store.data_record(spec)
    store.save_data(spec, summary(88.0), "Other CPU")
    store.save_data(spec, summary(88.0), "Other CPU")
    record = store.data_record(spec)
    assert store.load_data(spec) == summary(90.0)
    assert record["rebuilds"] == [{"cpu": "Other CPU", "summary": summary(88.0)}]
    store.save_data(spec, summary(88.0, probe=2.0), "Other CPU")  # the same tiers, another probe return

    text = data_section(Grid(tiny_paper(tmp_path), params, store))
    assert "| Hopper-v5 | expert tqc | expert 100 (90) | 2 / 2 |" in text
    # listed once: the report shows the tiers, which are the same
    assert text.count("- Hopper-v5, on Other CPU: expert 100 (88)") == 1


def test_online_runs_that_started_from_other_weights_than_the_offline_table_are_named(tmp_path: Path) -> None:
    from rail.grid.report import deployed_line, online_runs
    from rail.grid.spec import offline_cell, online_cell

    params, paper = tiny_params(), tiny_paper(tmp_path)
    paper = dataclasses.replace(paper, online=dataclasses.replace(paper.online, methods=["frozen", "bi"]))
    store, data = ResultStore(tmp_path), data_spec(params, "Hopper-v5")
    grid = Grid(paper, params, store)

    def recorded() -> dict:  # what the online section gathers from the runs it reads
        return {
            ("Hopper-v5", m, 0.1): {
                s: r["deployed"] for s, r in online_runs(grid, "Hopper-v5", m, 0.1, "raw").items()
            }
            for m in ("frozen", "bi")
        }

    assert deployed_line(grid, recorded()) == ""  # nothing recorded yet: no line
    for block in paper.blocks("Hopper-v5", "rail"):  # frozen and bi deploy RAIL's policies
        store.save(offline_cell(params, data, "rail", block), {"deployed": [f"w{s}" for s in block]}, "AMD")
        for method in ("frozen", "bi"):
            started = {s: "other" if (method, s) == ("bi", 3) else f"w{s}" for s in block}
            runs = {str(s): {"deployed": d, "episodes": []} for s, d in started.items()}
            store.save(online_cell(params, data, method, 0.1, "raw", block), {"runs": runs}, "AMD")
    assert deployed_line(grid, recorded()) == (
        "Deployed weights: 7 of 8 online runs recording them started from the policy and filter that the "
        "offline table evaluated for their seed; other weights: Hopper-v5 bi σ = 0.1 (seeds 3).\n\n"
    )


def test_differences_between_cells_of_two_cpus_are_marked_and_the_builds_listed(tmp_path: Path) -> None:
    from rail.grid.report import ablation_section, offline_section
    from rail.grid.spec import offline_cell

    params = dataclasses.replace(tiny_params(), evaluate=EvaluateConfig(episodes=2, sigmas=[0.0]))
    paper = dataclasses.replace(
        tiny_paper(tmp_path), methods=["bc-expert", "ccil", "dwbc"], ablations={"ccil": ["bc-expert", "dwbc"]}
    )
    store, data = ResultStore(tmp_path), data_spec(params, "Hopper-v5")
    built_on = {"bc-expert": ["Intel", "Intel"], "ccil": ["AMD", "AMD"], "dwbc": ["Intel", "Intel @ 2.00GHz"]}
    for method, level in (("bc-expert", 50.0), ("ccil", 80.0), ("dwbc", 60.0)):
        for block, cpu in zip(paper.blocks("Hopper-v5", method), built_on[method], strict=True):
            scores = [[level + s, level + s + 1.0] for s in block]  # D4RL scores, per seed and episode
            evaluation = {"raw": {"sigma=0.0": {"scores": scores}}}
            store.save(offline_cell(params, data, method, block), {"evaluation": evaluation}, cpu)
    grid = Grid(paper, params, store)
    assert grid.builds(data, "dwbc") == dict.fromkeys([0, 1, 2, 3], "Intel")  # one model, whatever its clock

    metrics: dict = {}
    text = offline_section(grid, "raw", metrics)
    rows = text.split("Seed-paired difference to")[1].splitlines()
    delta = next(line for line in rows if line.startswith("| Hopper-v5 |"))
    assert delta.startswith("| Hopper-v5 | 0 | +30.0 [+30.0, +30.0]*† | +10.0 [+10.0, +10.0]* |")
    assert "**82.0 [81.0, 83.0]**†" in text  # the best row's lead rests on differences across builds
    entry = metrics["Hopper-v5"]
    assert entry["ccil"]["sigma=0.0"]["delta_to_bc-expert_across_builds"] is True
    assert entry["dwbc"]["sigma=0.0"]["delta_to_bc-expert_across_builds"] is False
    ablation = next(
        line for line in ablation_section(grid, "raw").splitlines() if line.startswith("| Hopper")
    )
    assert ablation == "| Hopper-v5 | 0 | +30.0 [+30.0, +30.0]*† | +20.0 [+20.0, +20.0]*† |"
    assert "- Hopper-v5: Intel: bc-expert, dwbc; AMD: ccil" in data_section(grid)


def test_online_differences_across_two_cpus_are_marked_in_the_verdict_pairwise_and_frozen_columns() -> None:
    from rail.grid.report import OnlineCell, pairwise_line, verdict_line

    score = {
        m: {s: base + s for s in range(4)} for m, base in (("rail", 60.0), ("frozen", 50.0), ("bi", 59.0))
    }
    score["bi"][0] += 0.5  # not a constant difference: its CI has width
    builds = {"rail": dict.fromkeys(range(4), "AMD"), "frozen": dict.fromkeys(range(4), "AMD")}
    builds["bi"] = {0: "AMD", 1: "AMD", 2: "Intel", 3: "Intel"}  # one block on each CPU
    verdict = verdict_line("Hopper-v5, σ = 0.1", score, builds=builds)
    assert verdict is not None and "beats frozen +10.0 [+10.0, +10.0], bi +0.9 [" in verdict
    assert verdict.endswith("]†")  # rail − bi crosses builds, rail − frozen does not
    line = pairwise_line("Hopper-v5, σ = 0.1", score, builds)
    assert "rail > frozen (10.0);" not in line and "rail > frozen (10.0)," in line
    assert "rail > bi (0.9)†" in line and "bi > frozen (9.1)†" in line
    episodes = [{"score": 1.0, "updates": 0, "gradient_steps": 0, "shifted_fraction": 0.0, "steps": 5}]
    runs = dict.fromkeys(range(4), episodes)
    mixed = OnlineCell.of(runs, score["bi"], builds["bi"], (score["frozen"], builds["frozen"]))
    same = OnlineCell.of(runs, score["rail"], builds["rail"], (score["frozen"], builds["frozen"]))
    assert mixed.cells(4, None)[1].endswith("†") and not same.cells(4, None)[1].endswith("†")
    assert (
        mixed.metrics()["delta_to_frozen_across_builds"]
        and not same.metrics()["delta_to_frozen_across_builds"]
    )
