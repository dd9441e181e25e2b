"""The MCAP record of one online run: the source of truth that `rail audit` reads and `rail replay` redraws.

Channels (JSON messages, JSON-schema described): `/rail/step` (one message per env step, no sampling),
`/rail/update` (one per online update) and `/rail/episode` (one per finished episode). Run parameters and
upstream hashes are MCAP metadata. The writer closes a chunk at the end of every episode, so a crashed run's
file reads back up to its last finished episode.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import orjson
import polars as pl
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from rail.errors import RailError

PROFILE = "rail"
_ARRAY = {"type": "array", "items": {"type": "number"}}
_NUMBER, _INT, _BOOL = {"type": "number"}, {"type": "integer"}, {"type": "boolean"}

# Field -> JSON schema of the three channels; descriptions say what each field holds.
STEP_FIELDS: dict[str, dict[str, Any]] = {
    "episode": _INT | {"description": "episode index in the run, from 0"},
    "step": _INT | {"description": "step within the episode, from 0"},
    "global_step": _INT | {"description": "step within the run"},
    "sim_time": _NUMBER | {"description": "simulated seconds since the episode began"},
    "true_obs": _ARRAY | {"description": "the simulator's observation"},
    "obs": _ARRAY | {"description": "the noisy observation the policy saw"},
    "qpos": _ARRAY | {"description": "MuJoCo generalised positions (draws the robot)"},
    "action": _ARRAY | {"description": "the action applied (clipped to the action space)"},
    "reward": _NUMBER,
    "kappa": _NUMBER | {"description": "shift score κ(s) of the observed state"},
    "p_expert": _NUMBER | {"description": "P_E(s), inclusion probability under the expert data"},
    "p_supp": _NUMBER | {"description": "P_S(s), inclusion probability under the supplementary data"},
    "shifted": _BOOL | {"description": "κ(s) < κ_TH"},
    "shift_count": _INT | {"description": "the update-time manager's counter after this step"},
    "d": _NUMBER | {"description": "discriminator output d(s, a) for the action taken"},
}
UPDATE_FIELDS: dict[str, dict[str, Any]] = {
    "update": _INT | {"description": "update index in the run, from 0"},
    "episode": _INT,
    "step": _INT,
    "global_step": _INT,
    "trigger": {"type": "string", "description": "shift (N_ds shifted steps in a row) or schedule"},
    "samples": _INT | {"description": "rows of D_X the update drew from"},
    "disc_loss_before": _NUMBER,
    "disc_loss_after": _NUMBER,
    "policy_loss_before": _NUMBER,
    "policy_loss_after": _NUMBER,
    "seconds": _NUMBER | {"description": "wall time of the update"},
}
EPISODE_FIELDS: dict[str, dict[str, Any]] = {
    "episode": _INT,
    "global_step": _INT | {"description": "the episode's last step within the run"},
    "steps": _INT,
    "return": _NUMBER,
    "score": _NUMBER | {"description": "D4RL normalised score"},
    "shifted_fraction": _NUMBER,
    "updates": _INT,
    "update_seconds": _NUMBER,
}
CHANNELS = {"/rail/step": STEP_FIELDS, "/rail/update": UPDATE_FIELDS, "/rail/episode": EPISODE_FIELDS}


def _schema(name: str, fields: dict[str, dict[str, Any]]) -> bytes:
    return json.dumps(
        {"title": name, "type": "object", "properties": fields, "required": list(fields)}
    ).encode()


class McapRunWriter:
    """Writes one run; `close()` writes the summary. Times are simulated time of the run, in ns."""

    def __init__(self, stream: IO[bytes], metadata: dict[str, dict[str, str]]) -> None:
        self.writer = Writer(stream, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="rail")
        self.channels = {}
        for topic, fields in CHANNELS.items():
            schema = self.writer.register_schema(
                name=f"rail.{topic.rsplit('/', 1)[1]}", encoding="jsonschema", data=_schema(topic, fields)
            )
            self.channels[topic] = self.writer.register_channel(topic, "json", schema)
        for name, values in metadata.items():
            self.writer.add_metadata(name, values)
        self.sequence = 0

    def write(self, topic: str, message: dict[str, Any], time_ns: int) -> None:
        self.writer.add_message(
            self.channels[topic],
            log_time=time_ns,
            publish_time=time_ns,
            sequence=self.sequence,
            data=orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY),
        )
        self.sequence += 1

    def end_episode(self, message: dict[str, Any], time_ns: int) -> None:
        """Write the episode record and push it to disk: everything up to here survives a crash."""
        self.write("/rail/episode", message, time_ns)
        self.writer.flush()

    def close(self) -> None:
        self.writer.finish()


@dataclass(frozen=True)
class RunLog:
    """A run read back: metadata, and one polars frame per channel."""

    path: Path
    metadata: dict[str, dict[str, str]]
    steps: pl.DataFrame
    updates: pl.DataFrame
    episodes: pl.DataFrame
    complete: bool  # False: the run stopped early (a crash or a kill); frames end at its last episode

    @property
    def run(self) -> dict[str, str]:
        return self.metadata.get("run", {})


def _frame(rows: list[dict[str, Any]], fields: dict[str, dict[str, Any]]) -> pl.DataFrame:
    if not rows:
        return pl.DataFrame({name: [] for name in fields})
    return pl.DataFrame(rows)


def read_run(path: Path) -> RunLog:
    """Read a run's MCAP; an unfinished file (no summary) is read linearly up to its last whole chunk."""
    rows: dict[str, list[dict[str, Any]]] = {topic: [] for topic in CHANNELS}
    metadata: dict[str, dict[str, str]] = {}
    complete = True
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            try:
                summary = reader.get_summary()
            except McapError:
                summary = None
            if summary is None:
                complete = False
                fh.seek(0)
                _read_linear(fh, rows, metadata)
            else:
                metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                for _, channel, message in reader.iter_messages(topics=list(CHANNELS)):
                    rows[channel.topic].append(orjson.loads(message.data))
    except FileNotFoundError:
        raise RailError(f"{path}: not found (an online run writes logs/online/...)") from None
    except (McapError, orjson.JSONDecodeError, ValueError) as exc:
        raise RailError(f"{path}: not a readable rail MCAP file ({type(exc).__name__}: {exc})") from None
    if "run" not in metadata:
        raise RailError(f"{path}: no 'run' metadata; not written by `rail online`")
    episodes = rows["/rail/episode"]
    last = episodes[-1]["episode"] if episodes else -1
    # an unfinished file may hold steps of an episode that never ended: keep whole episodes only
    steps = [r for r in rows["/rail/step"] if r["episode"] <= last]
    updates = [r for r in rows["/rail/update"] if r["episode"] <= last]
    return RunLog(
        path=path,
        metadata=metadata,
        steps=_frame(steps, STEP_FIELDS),
        updates=_frame(updates, UPDATE_FIELDS),
        episodes=_frame(episodes, EPISODE_FIELDS),
        complete=complete,
    )


def _read_linear(fh: IO[bytes], rows: dict[str, list[dict[str, Any]]], metadata: dict) -> None:
    """Records in file order until the file ends or breaks off (a chunk cut short by a crash)."""
    topics: dict[int, str] = {}
    try:
        for record in StreamReader(fh).records:
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Message) and topics.get(record.channel_id) in rows:
                rows[topics[record.channel_id]].append(orjson.loads(record.data))
    except (McapError, EOFError, ValueError, struct.error):
        pass  # the file breaks off here
