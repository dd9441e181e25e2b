"""`rail replay`: rebuild a run's rerun recording from its MCAP alone, and open the viewer on a display."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from rail.envs import make_env
from rail.errors import RailError
from rail.io import atomic_path
from rail.online.run import COLUMNS
from rail.telemetry.mcap_log import read_run
from rail.telemetry.rerun_log import RerunRunWriter
from rail.telemetry.robot import RobotModel


def replay(mcap: Path, out: Path) -> int:
    """Write `out` from `mcap`; returns the number of episodes drawn. No finished episode: no `.rrd`."""
    log = read_run(mcap)
    if log.episodes.is_empty():
        raise RailError(f"{mcap}: holds no finished episode; nothing to replay (no .rrd written)")
    missing = [k for k in COLUMNS if k not in log.steps.columns]
    if missing:
        raise RailError(
            f"{mcap}: its steps lack {', '.join(missing)} (recorded by an older rail; rerun `rail online`)"
        )
    run = log.run
    robot = RobotModel(make_env(run["env_id"]).unwrapped.model)  # type: ignore[attr-defined]
    with atomic_path(out) as tmp:
        writer = RerunRunWriter(
            tmp, robot, threshold=float(run["kappa_threshold"]), recording_id=run["recording_id"]
        )
        for episode in log.episodes.iter_rows(named=True):
            steps = log.steps.filter(log.steps["episode"] == episode["episode"])
            columns = {k: np.asarray(steps[k].to_list()) for k in COLUMNS}
            updates = log.updates.filter(log.updates["episode"] == episode["episode"]).to_dicts()
            writer.log_episode(episode["episode"], columns, updates)
            writer.log_episode_end(episode)
        writer.close()
    return log.episodes.height


def run_replay(mcap: Path, out: Path | None, *, view: bool) -> str:
    out = out or mcap.with_suffix(".replay.rrd")
    episodes = replay(mcap, out)
    viewer = shutil.which("rerun")
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if view and viewer and has_display:
        subprocess.Popen([viewer, str(out)])
        opened = "opened in the viewer"
    else:
        opened = f"no display here: open it with `rerun {out}`" if view else "viewer not requested"
    return f"replay {mcap}: {episodes} episodes -> {out} ({opened})"
