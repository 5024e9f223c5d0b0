"""TensorBoard event files beside a run's JSONL/CSV metrics (tensorboardX), and a reader.

`with_tensorboard(writer, eval_writer, task_names)` wraps the two
`MetricsWriter`s of a run so that every record also goes, as scalars at step
``env_steps``, to one event file in the run folder (``tensorboard --logdir
runs`` shows every run). Tags are the record's keys; per-task lists get the
task's name (``success/left``, ``embedding/entropy/right``), the ``[T, T]``
``embedding/kl`` matrix one tag per ordered pair (``embedding/kl/left/right``),
and evaluation records the prefix ``eval/``. Non-numeric and missing (None)
values are skipped.

Each record is written synchronously, as the JSONL/CSV line is (no writer
thread: tensorboardX's protobuf classes and our own TFRecord framing). A
resumed run re-writes the chunks after its checkpoint: its new event file
starts with a ``SessionLog.START`` at the first step written (a "purge
step"), so TensorBoard drops what earlier files logged from that step on
(its restart rule), as the JSONL/CSV files are cut back.

`read_scalars(path)` reads event files back ({tag: [(step, value)]}),
checking the TFRecord framing's masked CRC-32C and applying the same purge
rule.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import time
import uuid
import warnings
from pathlib import Path
from typing import Any, Iterator

SKIP_KEYS = ("env_steps",)


def scalars(record: dict[str, Any], task_names=None, prefix: str = "") -> Iterator[tuple[str, float]]:
    """(tag, value) for every finite number in `record`, lists flattened by task name (see module doc)."""
    names = list(task_names or [])

    def label(i: int) -> str:
        return names[i] if i < len(names) else str(i)

    def walk(tag: str, value):
        if isinstance(value, (bool, int, float)):
            if math.isfinite(value):
                yield tag, float(value)
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                yield from walk(f"{tag}/{label(i)}", v)

    for key, value in record.items():
        if key in SKIP_KEYS:
            continue
        if key.endswith("embedding/kl") and isinstance(value, list):  # drop the zero diagonal KL(p_i||p_i)
            for i, row in enumerate(value):
                for j, v in enumerate(row if isinstance(row, list) else []):
                    if i != j:
                        yield from walk(f"{prefix}{key}/{label(i)}/{label(j)}", v)
            continue
        yield from walk(prefix + key, value)


class TensorBoardWriter:
    """Scalars of records into one event file under `log_dir`, opened at the first record.

    Written synchronously, like the JSONL/CSV files (each `write` appends its events and closes
    the file; TFRecord framing, tensorboardX's protobuf classes): a record is on disk when
    `write` returns, with no background thread whose queue an exit, a crash or a reader could
    miss (tensorboardX's own writer queues events in a thread, and since 2.6.5 its ``flush``
    no longer waits for that queue).
    """

    def __init__(self, log_dir, task_names=None):
        self.log_dir = Path(log_dir)
        self.task_names = tuple(task_names or ())
        self.path: Path | None = None

    def write(self, record: dict[str, Any], prefix: str = "") -> None:
        from tensorboardX.proto import event_pb2, summary_pb2

        from skill_mjx.metrics import to_python

        record = to_python(record)
        step = int(record.get("env_steps", 0))
        events = []
        if self.path is None:
            # a unique suffix: a writer opened in the same second as another (a quick resume) gets its own file
            self.path = self.log_dir / (f"events.out.tfevents.{int(time.time()):010d}.{socket.gethostname()}"
                                        f".{os.getpid()}.{uuid.uuid4().hex[:8]}")
            self.log_dir.mkdir(parents=True, exist_ok=True)
            # TensorBoard's restart rule: what earlier files logged at steps >= `step` is dropped
            events += [event_pb2.Event(wall_time=time.time(), file_version="brain.Event:2"),
                       event_pb2.Event(wall_time=time.time(), step=step,
                                       session_log=event_pb2.SessionLog(status=event_pb2.SessionLog.START))]
        values = [summary_pb2.Summary.Value(tag=tag, simple_value=value)
                  for tag, value in scalars(record, self.task_names, prefix)]
        events.append(event_pb2.Event(wall_time=time.time(), step=step, summary=summary_pb2.Summary(value=values)))
        with self.path.open("ab") as f:
            f.write(b"".join(frame_record(e.SerializeToString()) for e in events))


class _Tee:
    """A `MetricsWriter` whose records also go to a `TensorBoardWriter` (with a tag prefix)."""

    def __init__(self, inner, tb: TensorBoardWriter, prefix: str):
        self.inner, self.tb, self.prefix = inner, tb, prefix

    def write(self, record: dict[str, Any]) -> None:
        self.inner.write(record)
        try:
            self.tb.write(record, self.prefix)
        except Exception as e:  # never stop training for a log file
            warnings.warn(f"TensorBoard logging failed ({type(e).__name__}: {e}); JSONL/CSV continue", RuntimeWarning)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def with_tensorboard(writer, eval_writer=None, task_names=None):
    """(writer, eval_writer) that also log to TensorBoard in the writers' run folder.

    None stays None (a run that writes nothing); without tensorboardX the writers are returned as they are.
    """
    if writer is None:
        return writer, eval_writer
    try:
        import tensorboardX  # noqa: F401
    except ImportError:
        warnings.warn("tensorboardX is not installed: no TensorBoard event files", RuntimeWarning)
        return writer, eval_writer
    tb = TensorBoardWriter(Path(writer.jsonl).parent, task_names)
    return _Tee(writer, tb, ""), (_Tee(eval_writer, tb, "eval/") if eval_writer is not None else None)


# ------------------------------------------------------------------ reading


def _crc32c_table():
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def masked_crc32c(data: bytes) -> int:
    """TFRecord's checksum: ((crc >> 15) | (crc << 17)) + 0xa282ead8, mod 2^32."""
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def frame_record(data: bytes) -> bytes:
    """One TFRecord: [len u64][masked crc(len) u32][data][masked crc(data) u32], little-endian."""
    header = struct.pack("<Q", len(data))
    return header + struct.pack("<I", masked_crc32c(header)) + data + struct.pack("<I", masked_crc32c(data))


def read_records(path) -> Iterator[bytes]:
    """The payloads of a TFRecord file: [len u64][crc(len) u32][data][crc(data) u32], CRCs checked."""
    data = Path(path).read_bytes()
    pos = 0
    while pos < len(data):
        if pos + 12 > len(data):
            raise ValueError(f"{path}: truncated record header at byte {pos}")
        header = data[pos:pos + 8]
        (length,), (crc_len,) = struct.unpack("<Q", header), struct.unpack("<I", data[pos + 8:pos + 12])
        if masked_crc32c(header) != crc_len:
            raise ValueError(f"{path}: bad length checksum at byte {pos}")
        body = data[pos + 12:pos + 12 + length]
        (crc_body,) = struct.unpack("<I", data[pos + 12 + length:pos + 16 + length])
        if len(body) != length or masked_crc32c(body) != crc_body:
            raise ValueError(f"{path}: bad data checksum at byte {pos}")
        yield body
        pos += 16 + length


def event_files(path) -> list[Path]:
    """The event files of a folder, oldest first (by their first event's wall time), or [path]."""
    from tensorboardX.proto import event_pb2

    path = Path(path)
    if not path.is_dir():
        return [path]

    def opened(f: Path) -> float:
        first = next(read_records(f), None)
        return event_pb2.Event.FromString(first).wall_time if first is not None else math.inf

    return sorted(path.glob("events.out.tfevents.*"), key=lambda f: (opened(f), f.name))


def read_scalars(path) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value)]} from the event files of `path` (a file, or a folder's files in order).

    A ``SessionLog.START`` at step s (a writer's ``purge_step``) drops the values
    read so far at steps >= s, as TensorBoard does for a restarted run.
    """
    from tensorboardX.proto import event_pb2

    out: dict[str, list[tuple[int, float]]] = {}
    for f in event_files(path):
        for raw in read_records(f):
            ev = event_pb2.Event.FromString(raw)
            if ev.HasField("session_log") and ev.session_log.status == event_pb2.SessionLog.START:
                out = {tag: [(s, v) for s, v in vals if s < ev.step] for tag, vals in out.items()}
            if ev.HasField("summary"):
                for v in ev.summary.value:
                    if v.HasField("simple_value"):
                        out.setdefault(v.tag, []).append((int(ev.step), float(v.simple_value)))
    return out
