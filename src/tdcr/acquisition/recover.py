"""`tdcr bag recover`: make a bag readable again after the recorder was killed (SIGKILL, power, full disk).

What a killed MCAP looks like: the header, complete chunks (the recorder flushes one every
`flush_period`), maybe half a chunk, and no data-end record, summary or footer; and no metadata.yaml,
which rosbags writes at close. rosbags' Reader refuses the folder ("Expected metadata file ... does
not exist") and `mcap`'s seeking reader fails reading a footer that is not there
(RecordLengthLimitExceeded or EndOfFile). `mcap`'s StreamReader, though, reads records front to back
until the cut. So: stream every complete record, and write them into a fresh bag (summary,
metadata.yaml) with the same schemas, channels, QoS and log times. The damaged file is kept beside it
as `<name>.mcap.damaged`: recovery never deletes data.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import parse_qos

from tdcr.acquisition.bagio import RECORDER_STATE, BagWriter, mcap_path, open_reader
from tdcr.errors import BagError


@dataclass
class RecoverReport:
    path: Path
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None
    complete: bool = False            # the file had its footer (nothing was cut)
    stopped_at: str = ""              # why reading stopped
    damaged_copy: Path | None = None

    def as_json(self) -> dict:
        return {"path": str(self.path), "messages": self.messages, "per_topic": self.per_topic,
                "first_s": None if self.first_ns is None else self.first_ns * 1e-9,
                "last_s": None if self.last_ns is None else self.last_ns * 1e-9,
                "had_footer": self.complete, "stopped_at": self.stopped_at,
                "damaged_copy": str(self.damaged_copy) if self.damaged_copy else None}


def is_readable(path: Path) -> bool:
    """True when rosbags opens the bag and the MCAP file has its summary."""
    try:
        reader = open_reader(path)
        reader.close()
    except BagError:
        return False
    return True


def _scan_into(src: Path, dst: BagWriter, report: RecoverReport) -> None:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    added: set[int] = set()
    with src.open("rb") as f:
        try:
            for rec in StreamReader(f, record_size_limit=1 << 30).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None or ch.schema_id not in schemas:
                        continue  # cannot be decoded without its channel: the file was cut before it
                    if rec.channel_id not in added:
                        sch = schemas[ch.schema_id]
                        qos = parse_qos(ch.metadata.get("offered_qos_profiles", "")) or [None]
                        dst.add_topic(ch.topic, sch.name, qos[0], msgdef=sch.data.decode())
                        added.add(rec.channel_id)
                    dst.write(ch.topic, rec.log_time, rec.data)
                    report.messages += 1
                    report.per_topic[ch.topic] = report.per_topic.get(ch.topic, 0) + 1
                    report.first_ns = rec.log_time if report.first_ns is None else min(report.first_ns, rec.log_time)
                    report.last_ns = rec.log_time if report.last_ns is None else max(report.last_ns, rec.log_time)
                elif isinstance(rec, (DataEnd, Footer)):
                    report.complete = True
                    report.stopped_at = "end of data"
                    break
            else:
                report.stopped_at = "end of file"
        except (McapError, struct.error, EOFError, ValueError) as err:
            # The cut: a record whose length runs past the end of the file, or garbage after it.
            report.stopped_at = f"truncated record ({type(err).__name__})"
        except ReaderError as err:
            raise BagError(f"{src}: unreadable QoS in a channel record: {err}") from err


def recover(path: str | Path, *, force: bool = False) -> RecoverReport:
    """Rewrite the bag at `path` (a bag folder) from its readable records; returns what was kept."""
    path = Path(path).resolve()
    src = mcap_path(path)
    if not src.exists():
        found = sorted(path.glob("*.mcap")) if path.is_dir() else []
        if len(found) != 1:
            raise BagError(f"no MCAP file in {path} (expected {src.name})")
        src = found[0]
    if not force and is_readable(path):
        raise BagError(f"{path} is readable already; nothing to recover (use --force to rewrite it)")
    report = RecoverReport(path=path)
    work = path.parent / f".{path.name}.recover"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    try:
        new_bag = work / path.name
        writer = BagWriter(new_bag, flush_period=3600.0)
        state_file = path / RECORDER_STATE
        if state_file.exists():
            try:
                state = json.loads(state_file.read_text())
                for key, value in state.get("custom_data", {}).items():
                    writer.set_custom(key, str(value))
            except (OSError, json.JSONDecodeError):
                pass  # a half-written sidecar: the bag itself still recovers
        try:
            _scan_into(src, writer, report)
        except BaseException:
            writer.close()
            raise
        writer.set_custom("tdcr.recovered", json.dumps(report.as_json()))
        writer.close()
        damaged = path / f"{src.name}.damaged"
        if damaged.exists():
            damaged = path / f"{src.name}.damaged.{os.getpid()}"
        os.replace(src, damaged)
        report.damaged_copy = damaged
        os.replace(mcap_path(new_bag), mcap_path(path))
        os.replace(new_bag / "metadata.yaml", path / "metadata.yaml")
        state_file.unlink(missing_ok=True)      # its content is in metadata.yaml custom_data now
    except OSError as err:
        raise BagError(f"recovering {path} failed: {err.strerror or err}; the original file is untouched "
                       f"unless it was renamed to .damaged") from err
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report
