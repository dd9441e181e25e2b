"""`rail demos` as users and DVC call it: bad input stops cleanly, good input writes every file."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rail.cli import main
from tests.conftest import REPO
from tests.test_imports import write_d4rl, write_env_d4rl, write_env_minari

TINY_PIPELINE = """
envs: [Hopper-v5]
seeds: [0, 1]
demos:
  source: train
  n_envs: 4
  expert_episodes: 6
  supplementary_transitions: {medium: 300, random: 300}
  train: {total_steps: 200, learning_starts: 100, checkpoints: 2, eval_episodes: 1}
density: {helper_steps: 50, components: [1, 2]}
discriminator: {methods: [rail, iswbc], steps: 60, lambda_warm_steps: 30, log_every: 20}
policy: {steps: 50, methods: [bc-expert, bc-all, iswbc, rail, rail-multiply, rail-capped]}
evaluate: {episodes: 1, sigmas: [0.0, 0.1], noise_spaces: [std, raw]}
online:
  methods: [rail, rail-noutm, bc-online, frozen]
  sigmas: [0.1]
  seeds: [1]
  episodes: 2
  n_ds: 5
  disc_steps: 2
  policy_steps: 2
  pool_size: 64
kappa_sweep: {thresholds: [0.0, 1.0], sigma: 0.1, seed: 1, episodes: 1}
methods: {}
online_methods: {}
"""


def run_cli(tmp_path: Path, params: str, env: str = "Hopper-v5") -> int:
    path = tmp_path / "params.yaml"
    path.write_text(params)
    return main(["--params", str(path), "demos", "--env", env, "--out", str(tmp_path / "demos")])


def test_help_lists_the_stages(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as code:
        main(["--help"])
    assert code.value.code == 0
    assert "demos" in capsys.readouterr().out


START_UP_PROBE = """
import importlib, pkgutil, sys
import rail.stages
from rail.methods import offline, online
for stage in pkgutil.iter_modules(rail.stages.__path__):
    importlib.import_module(f"rail.stages.{stage.name}")
for registry in (offline, online):
    for name in registry.method_names():
        registry.method_module(name)
print("sklearn" in sys.modules)
"""


def test_no_stage_and_no_method_loads_scikit_learn_before_it_fits() -> None:
    """scikit-learn with scipy.stats costs a process seconds to import; only fitting a GMM or a t-SNE needs
    it, so every stage (and the method registries that validating params.yaml imports) starts without it."""
    run = subprocess.run([sys.executable, "-c", START_UP_PROBE], capture_output=True, text=True, check=True)
    assert run.stdout.strip() == "False", run.stderr


@pytest.mark.parametrize(
    ("params", "env", "message"),
    [
        ("envs: [Hopper-v5]\ndemos: {n_envs: -1}\n", "Hopper-v5", "field 'demos.n_envs': must be >= 1"),
        ("envs: [Hopper-v5]\n", "Humanoid-v5", "unknown env 'Humanoid-v5'"),
        (
            "envs: [Hopper-v5]\ndemos: {source: zoo, zoo: {agents_dir: /nonexistent/agents}}\n",
            "Hopper-v5",
            "field 'demos.zoo.agents_dir': folder /nonexistent/agents not found",
        ),
        ("envs: [Hopper-v5]\ndemos: {source: d4rl}\n", "Hopper-v5", "field 'demos.imports.Hopper-v5.expert'"),
        (
            "envs: [Hopper-v5]\ndemos: {source: d4rl, supplementary_transitions: {}, "
            "imports: {Hopper-v5: {expert: /nonexistent.hdf5}}}\n",
            "Hopper-v5",
            "/nonexistent.hdf5: file not found",
        ),
    ],
)
def test_bad_input_exits_non_zero_with_one_message_and_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], params: str, env: str, message: str
) -> None:
    assert run_cli(tmp_path, params, env) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "demos" / env).exists()
    assert (
        not any(p.name.endswith(".tmp") for p in (tmp_path / "demos").glob(".*"))
        if (tmp_path / "demos").exists()
        else True
    )


def test_dataset_that_does_not_fit_the_env_leaves_the_previous_output_intact(tmp_path: Path) -> None:
    write_env_d4rl(tmp_path / "ok.hdf5", "Hopper-v5", [5, 5], next_obs=True, states=False)
    ok = (
        "envs: [Hopper-v5]\ndemos: {source: d4rl, supplementary_transitions: {}, "
        f"imports: {{Hopper-v5: {{expert: {tmp_path / 'ok.hdf5'}}}}}}}\n"
    )
    assert run_cli(tmp_path, ok) == 0
    before = (tmp_path / "demos" / "Hopper-v5" / "expert.parquet").read_bytes()
    write_d4rl(tmp_path / "walker.hdf5", [5], ends=["timeout"], next_obs=True, obs_dim=17)
    assert run_cli(tmp_path, ok.replace("ok.hdf5", "walker.hdf5")) == 2
    assert (tmp_path / "demos" / "Hopper-v5" / "expert.parquet").read_bytes() == before
    assert sorted(p.name for p in (tmp_path / "demos").iterdir()) == ["Hopper-v5"]


def test_import_sources_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_env_minari(tmp_path / "expert-v0", "Hopper-v5", [10, 12], states=False, seed=1)
    write_env_minari(tmp_path / "random-v0", "Hopper-v5", [3, 4, 5], states=False, seed=2)
    params = (
        "envs: [Hopper-v5]\ndemos: {source: minari, supplementary_transitions: {random: 1000}, imports: "
        f"{{Hopper-v5: {{expert: {tmp_path / 'expert-v0'}, random: {tmp_path / 'random-v0'}}}}}}}\n"
    )
    assert run_cli(tmp_path, params) == 0
    summary = json.loads((tmp_path / "demos" / "Hopper-v5" / "summary.json").read_text())
    assert summary["source"] == "minari" and summary["tiers"]["expert"]["transitions"] == 22
    assert summary["tiers"]["random"]["transitions"] == 12  # smaller than asked: taken whole
    assert (
        summary["tiers"]["random"]["dataset_score"] == 0
        and summary["tiers"]["expert"]["dataset_score"] == 100
    )
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("demos Hopper-v5: minari")


def dvc(work: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "DVC_NO_ANALYTICS": "1",
        "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
        "SOURCE_DATE_EPOCH": "1767225600",  # the MCAP logs' time origin, else the wall clock
    }
    return subprocess.run(["dvc", *args], cwd=work, env=env, capture_output=True, text=True, timeout=600)


def outputs(work: Path) -> dict[str, bytes]:
    """Every file the pipeline wrote, by path."""
    return {
        str(p.relative_to(work)): p.read_bytes()
        for folder in ("data", "metrics", "reports", "logs/online")
        for p in sorted((work / folder).rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def tiny_repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The real pipeline file, on a tiny recipe, in a scratch repository, run once."""
    work = tmp_path_factory.mktemp("pipeline") / "repo"
    work.mkdir()
    for name in ("dvc.yaml", "rail"):
        (shutil.copytree if (REPO / name).is_dir() else shutil.copy)(REPO / name, work / name)
    (work / "params.yaml").write_text(TINY_PIPELINE)
    subprocess.run(["git", "init", "-q"], cwd=work, check=True)
    for args in (("init", "-q"), ("repro", "-q")):
        done = dvc(work, *args)
        assert done.returncode == 0, done.stderr + done.stdout
    return work


def test_dvc_repro_runs_the_whole_pipeline(tiny_repo: Path) -> None:
    """Every stage, then nothing to redo."""
    work = tiny_repo
    done = dvc(work, "status")
    assert done.returncode == 0 and "up to date" in done.stdout, done.stdout
    assert (work / "data" / "demos" / "Hopper-v5" / "random.parquet").is_file()
    lock = (work / "dvc.lock").read_text()
    for stage in (
        "check-params",
        "demos@Hopper-v5",
        "density@Hopper-v5",
        "discriminator@Hopper-v5-rail",
        "dynamics@Hopper-v5",
        "policy@Hopper-v5-rail-multiply",
        "evaluate@Hopper-v5-iswbc",
        "report",
        "online@Hopper-v5-bc-online-0.1-1",
        "kappa-sweep@Hopper-v5",
        "online-report",
    ):
        assert stage in lock
    metrics = json.loads((work / "metrics" / "offline.json").read_text())
    assert list(metrics) == ["std", "raw"]  # the order of evaluate.noise_spaces: the first is the headline
    cell = metrics["std"]["Hopper-v5"]["rail"]["sigma=0.1"]
    assert cell["n_seeds"] == 2 and cell["n_episodes"] == 1 and np.isfinite(cell["score_mean"])
    assert set(metrics["raw"]["Hopper-v5"]) == {
        "bc-expert",
        "bc-all",
        "iswbc",
        "rail",
        "rail-multiply",
        "rail-capped",
    }
    report = (work / "reports" / "offline.md").read_text()
    assert "RAIL (paper)" in report and "| Hopper-v5 | 0.1 |" in report
    assert report.index("## Headline: `std` noise") < report.index("## `raw` noise")
    assert "Seed-paired Δ to bc-expert" in report
    dynamics = json.loads((work / "data" / "dynamics" / "Hopper-v5" / "summary.json").read_text())
    assert dynamics["models"] == {}  # no method of the recipe learns from a dynamics model: nothing trained
    log = (work / "metrics" / "discriminator" / "Hopper-v5" / "rail.tsv").read_text().splitlines()
    assert log[0].split("\t")[:3] == ["step", "lambda", "L_disc"] and len(log) == 4
    online = json.loads((work / "metrics" / "online.json").read_text())["Hopper-v5"]
    assert set(online) == {"rail", "rail-noutm", "bc-online", "frozen", "kappa_sweep"}
    assert online["frozen"]["sigma=0.1"]["updates"] == 0 and len(online["kappa_sweep"]) == 2
    for suffix in (".mcap", ".rrd"):
        assert (work / "logs" / "online" / "Hopper-v5" / "rail" / "sigma-0.1" / f"seed-1{suffix}").is_file()
    assert (work / "reports" / "online-Hopper-v5.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("seeds: [0, 1]", 'seeds: "abc"'), "field 'seeds': expected list"),
        (
            ("  n_ds: 5", "  n_ds: 5\n  kappa_threshold: 5"),
            "field 'online.kappa_threshold': must be in [0, 1]",
        ),
    ],
)
def test_bad_params_under_dvc_repro_stop_first_and_lose_nothing(
    tiny_repo: Path, edit: tuple[str, str], message: str
) -> None:
    """DVC deletes a stage's outputs before rerunning it: the check-params stage must stop the run first.
    A type at the top and a range deep in a section; test_config checks every message in-process."""
    params = tiny_repo / "params.yaml"
    before = outputs(tiny_repo)
    assert TINY_PIPELINE.count(edit[0]) == 1
    params.write_text(TINY_PIPELINE.replace(*edit))
    try:
        done = dvc(tiny_repo, "repro")
        assert done.returncode != 0
        assert message in done.stderr + done.stdout, done.stderr + done.stdout
        after = outputs(tiny_repo)
        assert {k: v for k, v in after.items() if k != "data/params.checked"} == {
            k: v for k, v in before.items() if k != "data/params.checked"
        }
    finally:
        params.write_text(TINY_PIPELINE)
    done = dvc(tiny_repo, "repro")  # the good file again: only the check reruns, the rest is up to date
    assert done.returncode == 0, done.stderr
    assert "Running stage 'check-params'" in done.stdout and "Running stage 'demos" not in done.stdout


def test_a_forced_rerun_writes_the_same_bytes(tiny_repo: Path, tmp_path: Path) -> None:
    """Same machine, code and params: every stage rewrites identical files (no wall-clock time in them).
    Rerun's .rrd holds time-based chunk ids, so recordings are compared by content, in order."""
    before = outputs(tiny_repo)
    recordings = {k: tmp_path / f"{i}.rrd" for i, k in enumerate(before) if k.endswith(".rrd")}
    for name, copy in recordings.items():
        copy.write_bytes(before[name])
    done = dvc(tiny_repo, "repro", "-f", "-q")
    assert done.returncode == 0, done.stderr + done.stdout
    after = outputs(tiny_repo)
    assert sorted(after) == sorted(before)
    assert [k for k in before if after[k] != before[k] and k not in recordings] == []
    rerun = Path(sys.executable).parent / "rerun"
    for name, copy in recordings.items():
        same = subprocess.run(
            [str(rerun), "rrd", "compare", str(copy), str(tiny_repo / name)], capture_output=True, text=True
        )
        assert same.returncode == 0, f"{name}: {same.stderr[-1000:]}"
