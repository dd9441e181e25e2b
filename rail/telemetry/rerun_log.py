"""The rerun recording of one online run: the robot in 3D, κ against its threshold, P_E, P_S, reward and
return, how far the noisy observation and what the policy saw (the same, or a filter's estimate) lie from the
true state, and every update as a log line, on a `step` (within the run) and an `episode` timeline.

Data goes out one episode at a time with `send_columns`, so logging costs a few µs per step; the same
`log_episode` call draws a live run and a replay from MCAP, so both give the same recording.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rail.telemetry.robot import RobotModel, Shape

APP_ID = "rail-online"
COLORS = {
    "kappa": (31, 119, 180),
    "threshold": (214, 39, 40),
    "P_E": (44, 160, 44),
    "P_S": (255, 127, 14),
    "reward": (148, 103, 189),
    "return": (23, 190, 207),
    "d": (140, 86, 75),
    "observed": (127, 127, 127),
    "input": (31, 119, 180),
}
SERIES = {  # entity -> (legend name, colour key)
    "shift/kappa": ("κ(s)", "kappa"),
    "shift/threshold": ("κ_TH", "threshold"),
    "inclusion/P_E": ("P_E(s)", "P_E"),
    "inclusion/P_S": ("P_S(s)", "P_S"),
    "reward/step": ("reward", "reward"),
    "reward/return": ("return so far", "return"),
    "discriminator/d": ("d(s, a)", "d"),
    "error/observed": ("noisy observation", "observed"),
    "error/policy_input": ("what the policy saw", "input"),
    "episode/return": ("episode return", "return"),
    "episode/score": ("D4RL score", "reward"),
}


def blueprint(tracked: str) -> rrb.Blueprint:
    """Robot on the left, updates under it; per-step curves stacked on the right, per-episode curves below them.

    The 3D eye follows `tracked` (the robot's root body) from a few metres away: framed on the whole scene,
    the robot is a speck on the floor. Each quantity has its own axis: a D4RL score (0-100) or a step reward
    drawn beside returns in the thousands would be a flat line.
    """
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="κ(s) and threshold", origin="shift"),
        rrb.TimeSeriesView(name="P_E and P_S", origin="inclusion"),
        rrb.TimeSeriesView(name="reward", origin="reward/step"),
        rrb.TimeSeriesView(name="return so far", origin="reward/return"),
        rrb.TimeSeriesView(name="d(s, a) of the action taken", origin="discriminator"),
        rrb.TimeSeriesView(name="error vs the true state (rms over dims)", origin="error"),
        rrb.Horizontal(
            rrb.TimeSeriesView(name="episode return", origin="episode/return"),
            rrb.TimeSeriesView(name="D4RL score", origin="episode/score"),
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    name="robot",
                    origin="world",
                    eye_controls=rrb.EyeControls3D(
                        position=(1.0, -4.0, 1.5), look_target=(0.0, 0.0, 0.5), tracking_entity=tracked
                    ),
                ),
                rrb.TextLogView(name="updates", origin="events"),
                row_shares=[3, 1],
            ),
            plots,
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline="step"),
        collapse_panels=True,
    )


def _log_shape(rec: rr.RecordingStream, path: str, shape: Shape) -> None:
    color = [shape.rgba]
    if shape.kind == "capsule":
        radius, half = shape.size[0], shape.size[1]
        # rerun's capsule runs from its origin along +z; MuJoCo's is centred on the geom
        axis = _rotate(shape.quat_xyzw, np.array([0.0, 0.0, 1.0]))
        rec.log(
            path,
            rr.Capsules3D(
                lengths=[2 * half],
                radii=[radius],
                translations=[shape.pos - half * axis],
                quaternions=[shape.quat_xyzw],
                colors=color,
            ),
            static=True,
        )
    elif shape.kind in ("sphere", "ellipsoid"):
        radii = [shape.size[0]] * 3 if shape.kind == "sphere" else list(shape.size)
        rec.log(
            path,
            rr.Ellipsoids3D(
                half_sizes=[radii], centers=[shape.pos], quaternions=[shape.quat_xyzw], colors=color
            ),
            static=True,
        )
    else:  # box, or a plane drawn as a thin slab (an infinite plane as 20 m square)
        half = (
            list(shape.size) if shape.kind == "box" else [shape.size[0] or 10.0, shape.size[1] or 10.0, 0.005]
        )
        rec.log(
            path,
            rr.Boxes3D(
                half_sizes=[half],
                centers=[shape.pos],
                quaternions=[shape.quat_xyzw],
                colors=[(200, 200, 200, 255)] if shape.kind == "plane" else color,
                fill_mode="solid",
            ),
            static=True,
        )


def _rotate(quat_xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    x, y, z, w = quat_xyzw
    u = np.array([x, y, z])
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


class RerunRunWriter:
    """Streams a run into an `.rrd` file with the default blueprint."""

    def __init__(self, path: Path, robot: RobotModel, *, threshold: float, recording_id: str) -> None:
        self.robot, self.threshold = robot, threshold
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        self.rec.save(path, default_blueprint=blueprint(f"world/robot/{robot.bodies[1]}"))
        for entity, (name, color) in SERIES.items():
            self.rec.log(entity, rr.SeriesLines(names=name, colors=[COLORS[color]]), static=True)
        for shape_index, shape in enumerate(robot.shapes):
            body = "world/floor" if shape.body == robot.bodies[0] else f"world/robot/{shape.body}"
            _log_shape(self.rec, f"{body}/geom_{shape_index}", shape)
        # static data out of the batcher before the first episode: the chunk order then does not depend on
        # how long that episode takes, so a live run and its replay compare equal in order
        self.rec.flush()

    def log_episode(self, episode: int, columns: dict[str, np.ndarray], updates: list[dict]) -> None:
        """One episode: `columns` holds the per-step arrays of `rail.online.run.COLUMNS`."""
        steps = np.asarray(columns["global_step"], dtype=np.int64)
        n = len(steps)
        if n == 0:
            return
        times = [
            rr.TimeColumn("step", sequence=steps),
            rr.TimeColumn("episode", sequence=np.full(n, episode)),
        ]
        pos, quat = self.robot.poses(columns["qpos"])
        for b in range(1, len(self.robot.bodies)):
            self.rec.send_columns(
                f"world/robot/{self.robot.bodies[b]}",
                indexes=times,
                columns=rr.Transform3D.columns(translation=pos[:, b], quaternion=quat[:, b]),
            )
        reward = np.asarray(columns["reward"], dtype=np.float64)
        series = {
            "shift/kappa": columns["kappa"],
            "shift/threshold": np.full(n, self.threshold),
            "inclusion/P_E": columns["p_expert"],
            "inclusion/P_S": columns["p_supp"],
            "reward/step": reward,
            "reward/return": np.cumsum(reward),
            "discriminator/d": columns["d"],
            "error/observed": rms_error(columns["observed"], columns["true_obs"]),
            "error/policy_input": rms_error(columns["obs"], columns["true_obs"]),
        }
        for entity, values in series.items():
            self.rec.send_columns(
                entity, indexes=times, columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64))
            )
        if updates:
            self.rec.send_columns(
                "events/updates",
                indexes=[
                    rr.TimeColumn("step", sequence=[u["global_step"] for u in updates]),
                    rr.TimeColumn("episode", sequence=[episode] * len(updates)),
                ],
                columns=rr.TextLog.columns(
                    text=[_describe(u) for u in updates], level=["INFO"] * len(updates)
                ),
            )

    def log_episode_end(self, record: dict) -> None:
        times = [
            rr.TimeColumn("step", sequence=[record["global_step"]]),
            rr.TimeColumn("episode", sequence=[record["episode"]]),
        ]
        for name in ("return", "score"):
            self.rec.send_columns(
                f"episode/{name}", indexes=times, columns=rr.Scalars.columns(scalars=[float(record[name])])
            )

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def rms_error(values: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per step, the root mean square over dims of values − truth (raw units)."""
    return np.sqrt(np.mean((np.asarray(values, np.float64) - np.asarray(truth, np.float64)) ** 2, axis=-1))


def _describe(u: dict) -> str:
    """The update's log line: the losses the method has (a NaN or null one is left out)."""
    losses = [
        f"{name} loss {u[f'{key}_before']:.3f} -> {u[f'{key}_after']:.3f}"
        for name, key in (("disc", "disc_loss"), ("policy", "policy_loss"), ("model", "model_loss"))
        if _finite(u.get(f"{key}_before")) and _finite(u.get(f"{key}_after"))
    ]
    return f"update {u['update']} ({u['trigger']}) at episode {u['episode']} step {u['step']}: " + ", ".join(
        [f"{u['samples']} samples", *losses]
    )


def _finite(value: float | None) -> bool:
    return value is not None and bool(np.isfinite(value))
