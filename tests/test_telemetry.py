"""The recording side on its own: robot geometry for every env, the rerun blueprint, and the MCAP writer —
a valid file after every episode (read by the mcap package's own readers after a SIGKILL), per-run schemas,
and log times from the run's start."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Footer, Message
from mcap.stream_reader import StreamReader

from rail.envs import make_env
from rail.telemetry.mcap_log import McapRunWriter, read_run, start_time_ns
from rail.telemetry.rerun_log import _describe, blueprint
from rail.telemetry.robot import RobotModel

ROOT = Path(__file__).resolve().parents[1]
START = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z
STEP_NS = 8_000_000


@pytest.mark.parametrize("env_id", ["Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5"])
def test_the_robot_model_has_the_floor_and_every_limb(env_id: str) -> None:
    model = make_env(env_id).unwrapped.model  # type: ignore[attr-defined]
    robot = RobotModel(model)
    kinds = [s.kind for s in robot.shapes]
    assert len(robot.shapes) == model.ngeom  # these envs use planes, spheres and capsules only
    floor = [s for s in robot.shapes if s.body == robot.bodies[0]]
    assert [s.kind for s in floor] == ["plane"]
    assert kinds.count("capsule") >= 4
    assert {s.body for s in robot.shapes if s.kind != "plane"} <= set(robot.bodies[1:])


def _views(container: object) -> Iterator[object]:
    if hasattr(container, "origin"):  # a view; containers hold views and containers
        yield container
    else:
        for item in container.contents:  # type: ignore[attr-defined]
            yield from _views(item)


def test_the_blueprint_gives_each_quantity_its_own_axis() -> None:
    """A D4RL score (0-100) or a step reward beside returns in the thousands is a flat line."""
    origins = [v.origin for v in _views(blueprint("world/robot/torso").root_container)]  # type: ignore[attr-defined]
    assert origins[:2] == ["world", "events"]  # robot, the update log under it; then the plots
    for entity in ("reward/step", "reward/return", "episode/return", "episode/score"):
        assert origins.count(entity) == 1
    assert "reward" not in origins and "episode" not in origins


def test_the_update_log_line_holds_no_wall_time() -> None:
    update = {
        "update": 0,
        "trigger": "shift",
        "episode": 1,
        "step": 9,
        "samples": 30,
        "disc_loss_before": 1.0,
        "disc_loss_after": 0.5,
        "policy_loss_before": 2.0,
        "policy_loss_after": 1.5,
        "gradient_steps": 40,
    }
    assert "ms" not in _describe(update) and "seconds" not in _describe(update)


def test_the_update_log_line_names_the_losses_the_method_has() -> None:
    """ccil-kalman-online changes neither the discriminator nor the policy: NaN losses (null when read back
    from MCAP) are left out, its model's loss is shown."""
    update = {
        "update": 3,
        "trigger": "episode",
        "episode": 3,
        "step": 999,
        "samples": 4000,
        "disc_loss_before": float("nan"),
        "disc_loss_after": None,
        "policy_loss_before": float("nan"),
        "policy_loss_after": float("nan"),
        "model_loss_before": 0.0057,
        "model_loss_after": 0.0198,
        "gradient_steps": 500,
    }
    assert _describe(update) == (
        "update 3 (episode) at episode 3 step 999: 4000 samples, model loss 0.006 -> 0.020"
    )


WRITER = """
import os, sys
from rail.telemetry.mcap_log import McapRunWriter

path, episodes, close = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "close"
with open(path, "wb") as fh:
    writer = McapRunWriter(fh, {"run": {"env_id": "Hopper-v5"}}, obs_dim=3, act_dim=2, nq=4, start_ns=START)
    g = 0
    for e in range(episodes + (not close)):
        for t in range(300):
            step = {"episode": e, "step": t, "global_step": g, "obs": [0.1, 0.2, 0.3], "pad": "x" * 400}
            writer.write("/rail/step", step, g * STEP_NS)
            g += 1
        if e == episodes:
            os.kill(os.getpid(), 9)  # mid-episode: its 300 steps are in memory only
        writer.end_episode({"episode": e, "global_step": g - 1}, (g - 1) * STEP_NS)
    writer.close()
"""


def write_run(path: Path, episodes: int, *, close: bool) -> None:
    """A run in a child process; `close=False` kills it with SIGKILL inside episode `episodes`."""
    script = f"START, STEP_NS = {START}, {STEP_NS}\n{WRITER}"
    done = subprocess.run(
        [sys.executable, "-c", script, str(path), str(episodes), "close" if close else "kill"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == (0 if close else -9), done.stderr


def test_a_run_killed_with_sigkill_leaves_a_valid_mcap_up_to_its_last_episode(tmp_path: Path) -> None:
    path = tmp_path / "seed-0.partial.mcap"
    write_run(path, 3, close=False)
    with path.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)  # the seeking reader: footer, summary, chunk indexes
        messages = [m for _, _, m in reader.iter_messages()]
        statistics = reader.get_summary().statistics  # type: ignore[union-attr]
        fh.seek(0)
        records = list(StreamReader(fh, validate_crcs=True).records)  # the linear reader, to the footer
    assert len(messages) == statistics.message_count == 3 * 301
    assert messages[0].log_time == START and messages[-1].log_time == START + 899 * STEP_NS
    assert isinstance(records[-1], Footer)
    assert sum(isinstance(r, Message) for r in records) == 3 * 301
    log = read_run(path)
    assert not log.complete and log.episodes.height == 3 and log.steps.height == 900
    verify = subprocess.run(
        [str(Path(sys.executable).parent / "rerun"), "mcap", "check", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "RERUN_ANALYTICS": "0"},
    )
    assert verify.returncode == 0, verify.stderr[-2000:]


def test_a_closed_run_is_complete_and_a_kill_inside_the_episode_write_keeps_the_earlier_ones(
    tmp_path: Path,
) -> None:
    path = tmp_path / "run.mcap"
    write_run(path, 3, close=True)
    log = read_run(path)
    assert log.complete and log.episodes.height == 3 and log.metadata["run_end"] == {"episodes": "3"}
    # a kill during the one write that appends an episode: the data section breaks off inside its chunk
    with path.open("rb") as fh:
        last_chunk = make_reader(fh).get_summary().chunk_indexes[-1]  # type: ignore[union-attr]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: last_chunk.chunk_start_offset + 100])
    log = read_run(cut)
    assert not log.complete and log.episodes.height == 2 and log.steps.height == 600


def test_schemas_fix_array_widths_and_name_their_dialect(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_run(path, 1, close=True)
    with path.open("rb") as fh:
        schemas = {s.name: json.loads(s.data) for s in make_reader(fh).get_summary().schemas.values()}  # type: ignore[union-attr]
    step = schemas["rail.step"]
    assert step["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    widths = {k: (v.get("minItems"), v.get("maxItems")) for k, v in step["properties"].items()}
    assert widths["obs"] == widths["true_obs"] == widths["observed"] == (3, 3)  # a 4-wide obs fails
    assert widths["action"] == (2, 2) and widths["qpos"] == (4, 4) and widths["kappa"] == (None, None)
    assert "seconds" not in schemas["rail.update"]["properties"]
    assert "update_seconds" not in schemas["rail.episode"]["properties"]


def test_the_time_origin_is_source_date_epoch_when_set(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1767225600")
    assert start_time_ns() == START
    monkeypatch.delenv("SOURCE_DATE_EPOCH")
    assert start_time_ns() > START


def test_the_writer_needs_only_a_seekable_stream(tmp_path: Path) -> None:
    """An empty run (no episode yet) is already a valid MCAP with its metadata."""
    path = tmp_path / "empty.mcap"
    with path.open("wb") as fh:
        McapRunWriter(fh, {"run": {"env_id": "Hopper-v5"}}, obs_dim=3, act_dim=2, nq=4, start_ns=START)
    log = read_run(path)
    assert not log.complete and log.episodes.is_empty() and log.run == {"env_id": "Hopper-v5"}
