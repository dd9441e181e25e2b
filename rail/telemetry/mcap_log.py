"""The MCAP record of one online run: the source of truth that `rail audit` reads and `rail replay` redraws.

Channels (JSON messages, JSON-schema described): `/rail/step` (one message per env step, no sampling),
`/rail/update` (one per online update) and `/rail/episode` (one per finished episode). Run parameters and
upstream hashes are MCAP metadata; `close()` adds a `run_end` metadata record, the mark of a complete run.

Crash safety: after every finished episode the file is a complete MCAP (its chunk, data end, summary,
footer). The next episode's messages wait in memory; at its end the writer seeks back to the data end and
writes the new chunk, its message indexes and a new summary over the old one, in one write. A kill at any
other moment leaves a file that any MCAP reader reads up to the last finished episode.

Times: `log_time` = `publish_time` = the run's start + simulated time since the run began (the payload keeps
the simulated time). The start is `SOURCE_DATE_EPOCH` (seconds, the reproducible-builds convention) when set,
else the wall clock: viewers show a real date, and a rerun with SOURCE_DATE_EPOCH set is byte-identical.
"""

from __future__ import annotations

import json
import os
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import orjson
import polars as pl
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

from rail.errors import RailError

PROFILE = "rail"
END = "run_end"  # the metadata record that only `close()` writes
MAGIC = b"\x89MCAP0\r\n"
_ARRAY = {"type": "array", "items": {"type": "number"}}
_NUMBER, _INT, _BOOL = {"type": "number"}, {"type": "integer"}, {"type": "boolean"}
_LOSS = {"type": ["number", "null"]}  # null (NaN) where the method has no such loss

# Field -> JSON schema of the three channels; descriptions say what each field holds.
STEP_FIELDS: dict[str, dict[str, Any]] = {
    "episode": _INT | {"description": "episode index in the run, from 0"},
    "step": _INT | {"description": "step within the episode, from 0"},
    "global_step": _INT | {"description": "step within the run"},
    "sim_time": _NUMBER | {"description": "simulated seconds since the episode began"},
    "true_obs": _ARRAY | {"description": "the simulator's observation"},
    "observed": _ARRAY | {"description": "the noisy observation the env returned"},
    "obs": _ARRAY | {"description": "what the policy saw: the noisy observation, or its filter's estimate"},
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
    "trigger": {
        "type": "string",
        "description": "what started it: shift (N_ds shifted steps in a row), schedule (every N_ds steps), "
        "knowledge (BI: enough admitted samples), rollout (GAIL: a full rollout) or episode "
        "(ccil-kalman-online, ccil-kalman-select: each episode's end)",
    },
    "samples": _INT | {"description": "rows of D_X the update drew from"},
    "disc_loss_before": _LOSS,
    "disc_loss_after": _LOSS,
    "policy_loss_before": _LOSS
    | {
        "description": "the method's policy objective: BC's NLL (rail, bc-online, bi), TRPO's surrogate (gail)"
    },
    "policy_loss_after": _LOSS,
    "gradient_steps": _INT | {"description": "discriminator plus policy gradient steps of the update"},
    "model_loss_before": _LOSS
    | {"description": "ccil-kalman-online: its filter's process-model loss on the run's transitions"},
    "model_loss_after": _LOSS,
}
EPISODE_FIELDS: dict[str, dict[str, Any]] = {
    "episode": _INT,
    "global_step": _INT | {"description": "the episode's last step within the run"},
    "steps": _INT,
    "return": _NUMBER,
    "score": _NUMBER | {"description": "D4RL normalised score"},
    "shifted_fraction": _NUMBER,
    "updates": _INT,
    "gradient_steps": _INT,
}
CHANNELS = {"/rail/step": STEP_FIELDS, "/rail/update": UPDATE_FIELDS, "/rail/episode": EPISODE_FIELDS}


def start_time_ns() -> int:
    """The run's time origin: `SOURCE_DATE_EPOCH` if set (reproducible output), else now."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    return int(epoch) * 1_000_000_000 if epoch else time.time_ns()


def schema(topic: str, lengths: dict[str, int]) -> dict[str, Any]:
    """The JSON schema of a channel; `lengths` fixes the width of array fields (one run's env)."""
    fields = {
        name: spec | ({"minItems": lengths[name], "maxItems": lengths[name]} if name in lengths else {})
        for name, spec in CHANNELS[topic].items()
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": topic,
        "type": "object",
        "properties": fields,
        "required": list(fields),
    }


class McapRunWriter:
    """Writes one run to a seekable stream; `write` takes simulated ns since the run began.

    The file is a valid, indexed MCAP after `__init__` and after every `end_episode`."""

    def __init__(
        self,
        stream: IO[bytes],
        metadata: dict[str, dict[str, str]],
        *,
        obs_dim: int,
        act_dim: int,
        nq: int,
        start_ns: int,
    ) -> None:
        self.stream, self.start_ns = stream, start_ns
        lengths = {"true_obs": obs_dim, "observed": obs_dim, "obs": obs_dim, "action": act_dim, "qpos": nq}
        self.schemas = [
            Schema(
                id=i,
                name=f"rail.{t.rsplit('/', 1)[1]}",
                encoding="jsonschema",
                data=_json(schema(t, lengths)),
            )
            for i, t in enumerate(CHANNELS, 1)
        ]
        self.channels = {
            t: Channel(id=i, topic=t, message_encoding="json", schema_id=i, metadata={})
            for i, t in enumerate(CHANNELS, 1)
        }
        self.counts = dict.fromkeys(range(1, len(CHANNELS) + 1), 0)
        self.chunk_indexes: list[ChunkIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self._new_chunk()
        head = RecordBuilder()
        Header(profile=PROFILE, library="rail").write(head)
        # schemas and channels go in the data section too, so that a streaming read can decode messages
        for record in [*self.schemas, *self.channels.values()]:
            record.write(head)
        self.data_end = len(MAGIC) + head.count  # where the next chunk goes: the data end record's offset
        stream.write(MAGIC + head.end())
        self._commit([Metadata(name=name, metadata=values) for name, values in metadata.items()])

    def _new_chunk(self) -> None:
        self.chunk = RecordBuilder()
        self.chunk_index: dict[int, list[tuple[int, int]]] = {}  # channel -> (log time, offset in chunk)

    def write(self, topic: str, message: dict[str, Any], time_ns: int) -> None:
        """Buffer one message of the episode in progress; it reaches the file when the episode ends."""
        channel, log_time = self.channels[topic].id, self.start_ns + time_ns
        self.chunk_index.setdefault(channel, []).append((log_time, self.chunk.count))
        Message(
            channel_id=channel,
            log_time=log_time,
            publish_time=log_time,
            sequence=sum(self.counts.values()),
            data=orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY),
        ).write(self.chunk)
        self.counts[channel] += 1

    def end_episode(self, message: dict[str, Any], time_ns: int) -> None:
        """Write the episode record, then the episode's chunk and a new summary: the file is whole again."""
        self.write("/rail/episode", message, time_ns)
        self._commit([])

    def close(self) -> None:
        episodes = self.counts[self.channels["/rail/episode"].id]
        self._commit([Metadata(name=END, metadata={"episodes": str(episodes)})])

    def _commit(self, metadata: list[Metadata]) -> None:
        """Overwrite data end, summary and footer with the pending chunk, `metadata`, and a new summary."""
        start, tail = self.data_end, RecordBuilder()
        if self.chunk_index:
            self._write_chunk(tail, start)
        for record in metadata:
            offset = tail.count
            record.write(tail)
            self.metadata_indexes.append(
                MetadataIndex(offset=start + offset, length=tail.count - offset, name=record.name)
            )
        self.data_end = start + tail.count
        DataEnd(data_section_crc=0).write(tail)
        summary_start = start + tail.count
        summary, offsets_start = self._summary(summary_start)
        footer = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start)
        crc = zlib.crc32(footer, zlib.crc32(summary))  # the summary, then the footer up to its crc field
        # one write: a kill lands before it (the old file stands) or, rarely, inside it
        self.stream.seek(start)
        self.stream.write(tail.end() + summary + footer + struct.pack("<I", crc) + MAGIC)
        self.stream.truncate()
        self.stream.flush()

    def _write_chunk(self, out: RecordBuilder, offset: int) -> None:
        """The episode's messages as one zstd chunk at `offset`, followed by their message indexes."""
        data = self.chunk.end()
        times = [t for records in self.chunk_index.values() for t, _ in records]
        chunk = Chunk(
            compression="zstd",
            data=zstandard.compress(data),
            message_start_time=min(times),
            message_end_time=max(times),
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        chunk.write(out)
        length, index_offsets = out.count, {}
        for channel, records in self.chunk_index.items():
            index_offsets[channel] = offset + out.count
            MessageIndex(channel_id=channel, records=records).write(out)
        self.chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time,
                chunk_start_offset=offset,
                chunk_length=length,
                message_index_offsets=index_offsets,
                message_index_length=out.count - length,
                compression=chunk.compression,
                compressed_size=len(chunk.data),
                uncompressed_size=len(data),
            )
        )
        self._new_chunk()

    def _summary(self, start: int) -> tuple[bytes, int]:
        """Schemas, channels, statistics, chunk and metadata indexes, then the offsets of those groups."""
        indexes = self.chunk_indexes
        statistics = Statistics(
            attachment_count=0,
            channel_count=len(self.channels),
            channel_message_counts=dict(self.counts),
            chunk_count=len(indexes),
            message_count=sum(self.counts.values()),
            message_start_time=indexes[0].message_start_time if indexes else 0,
            message_end_time=max((i.message_end_time for i in indexes), default=0),
            metadata_count=len(self.metadata_indexes),
            schema_count=len(self.schemas),
        )
        groups: list[tuple[Opcode, list[McapRecord]]] = [
            (Opcode.SCHEMA, [*self.schemas]),
            (Opcode.CHANNEL, [*self.channels.values()]),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, [*indexes]),
            (Opcode.METADATA_INDEX, [*self.metadata_indexes]),
        ]
        out, offsets = RecordBuilder(), []
        for opcode, records in groups:
            begin = out.count
            for record in records:
                record.write(out)
            offsets.append(
                SummaryOffset(group_opcode=opcode, group_start=start + begin, group_length=out.count - begin)
            )
        offsets_start = start + out.count
        for record in offsets:
            record.write(out)
        return out.end(), offsets_start


def _json(value: dict[str, Any]) -> bytes:
    return json.dumps(value).encode()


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
    """Read a run's MCAP, complete if `close()` wrote its end mark; a file without a summary (a kill while
    an episode was being written) is read linearly up to its last whole chunk."""
    rows: dict[str, list[dict[str, Any]]] = {topic: [] for topic in CHANNELS}
    metadata: dict[str, dict[str, str]] = {}
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            try:
                summary = reader.get_summary()
            except McapError:
                summary = None
            if summary is None:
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
    # a file cut off inside a chunk (or from a writer that flushed mid-episode) may hold steps of an
    # episode that never ended: keep whole episodes only
    steps = [r for r in rows["/rail/step"] if r["episode"] <= last]
    updates = [r for r in rows["/rail/update"] if r["episode"] <= last]
    return RunLog(
        path=path,
        metadata=metadata,
        steps=_frame(steps, STEP_FIELDS),
        updates=_frame(updates, UPDATE_FIELDS),
        episodes=_frame(episodes, EPISODE_FIELDS),
        complete=END in metadata,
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
