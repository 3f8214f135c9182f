"""The recorder's core (ROS-free): bag writing, tension/mocap pairing, drop detection, health.

The recorder node hands it serialized messages plus the few decoded fields it needs (stamps,
tensions, tips, validity); this object decides what goes into the bag and what is reported.
Drops are counted two ways (issue: lose nothing silently): stamp gaps on every sensor stream (the
stamps are sampling times, so a gap is a missing sample), and the sources' own counters (DAQ sample
counter, Motive frame numbers) as the load-cell and mocap nodes report them on /diagnostics; the
report says where a loss happened. All of it ends up in the bag's metadata.yaml (custom_data
"tdcr.recorder") and on /diagnostics. Bag I/O runs on a writer thread (BackgroundWriter).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdcr.acquisition.background import BackgroundWriter
from tdcr.acquisition.bagio import RECORDER_COUNTS, RECORDER_STATE, BagWriter, qos
from tdcr.acquisition.gaps import StampGaps
from tdcr.acquisition.sync import SyncPair, TensionSync
from tdcr.description import RobotDescription
from tdcr.errors import BagError
from tdcr.interfaces import Health


@dataclass(frozen=True)
class TopicSpec:
    topic: str
    msgtype: str                 # rosbags name, e.g. sensor_msgs/msg/JointState
    reliable: bool = True
    transient_local: bool = False
    depth: int = 1000


# What upstream nodes report on /diagnostics, cumulative, by status name (each key is published there:
# tdcr.can.loadcell.LoadCellReader.health, tdcr.mocap.tracker / client health). The recorder keeps the
# first and last value seen while recording, so the difference is what happened during the recording.
DAQ_STATUS, TIPS_STATUS, LINK_STATUS = "load cells", "mocap tips", "mocap link"
UPSTREAM_COUNTERS = {
    DAQ_STATUS: ("samples", "lost_samples", "restarts", "frames_dropped"),   # by the DAQ's sample counter
    TIPS_STATUS: ("frames", "dropped_frames", "invalid_frames"),             # by Motive's frame numbers
    LINK_STATUS: ("kernel_drops", "rejected"),                               # datagrams lost / refused
}
UPSTREAM_DROP_KEYS = tuple(sorted({k for keys in UPSTREAM_COUNTERS.values() for k in keys}))
# The mocap node does not publish a frame with an occluded tip (docs/mocap.md): such frames are stamp
# gaps on /tdcr/mocap/tips that are not losses. This key counts them.
OCCLUSION_KEYS = ("invalid_frames",)
# Counter-based losses at the source: the load-cell node's DAQ sample-counter gaps and the mocap node's
# frame-number gaps. Without them the stamp gaps stand in.
DAQ_LOSS_KEYS = ("lost_samples",)
MOCAP_DROP_KEYS = ("dropped_frames",)


class Recording:
    """One bag being written. Not thread-safe: the node calls it from one callback group."""

    def __init__(self, robot: RobotDescription, path: str | Path, topics: list[TopicSpec], *,
                 max_skew: float = 0.005, flush_period: float = 0.5, state_period: float = 1.0,
                 custom: dict[str, str] | None = None) -> None:
        self.robot = robot
        # Extra metadata.yaml custom_data entries, written as given (e.g. "tdcr.asbuilt": the emulated
        # rig's as-built ground truth, JSON).
        self.custom = dict(custom or {})
        self.path = Path(path)
        # bag I/O (chunk writes, flushes, the state sidecar) runs on the writer's own thread, never on
        # the recorder's callback thread
        self.writer = BackgroundWriter(BagWriter(self.path, flush_period=flush_period))
        self.specs = {s.topic: s for s in topics}
        for s in topics:
            self.writer.add_topic(s.topic, s.msgtype, qos(reliable=s.reliable, transient_local=s.transient_local,
                                                          depth=s.depth))
        t = robot.topics
        self.sync = TensionSync(max_skew=max_skew)
        self.gaps = {t.tension: StampGaps(1.0 / robot.loadcells.rate),
                     t.mocap_tips: StampGaps(1.0 / robot.mocap.rate)}
        self.upstream: dict[str, dict[str, str]] = {}
        self.started = time.time()
        self.state_period = state_period
        self.heartbeat_period = 0.05        # s, the node's heartbeat timer (see heartbeat())
        self._hb_fd: int | None = None
        self._hb_len = 0
        self._last_state = 0.0
        self.first_stamp: float | None = None
        self.last_stamp: float | None = None
        self.write_errors_reported = False
        self.take_batch_max = 0      # most messages the node took from one subscription at once (its lag)

    # -- messages ------------------------------------------------------------------------------
    def record(self, topic: str, log_ns: int, raw: bytes) -> None:
        """Store one serialized message as it arrived."""
        if topic not in self.writer.counts:
            raise BagError(f"recorder got {topic}, which is not in its topic list")
        self.writer.write(topic, log_ns, raw)

    def on_tension(self, stamp: float, tensions: np.ndarray) -> list[SyncPair]:
        # (the DAQ counter is not in the message: the load-cell node's counters come via on_diagnostics)
        self._seen(stamp)
        self.gaps[self.robot.topics.tension].add(stamp)
        return self.sync.add_tension(stamp, tensions)

    def on_tips(self, stamp: float, proximal: np.ndarray, distal: np.ndarray, *, valid: bool,
                frame: int | None = None, stamp_ns: int | None = None) -> list[SyncPair]:
        self._seen(stamp)
        self.gaps[self.robot.topics.mocap_tips].add(stamp)
        return self.sync.add_frame(stamp, proximal, distal, valid=valid, frame=frame or 0, stamp_ns=stamp_ns,
                                   arrival=time.monotonic())

    def on_diagnostics(self, statuses: list[tuple[str, dict[str, str]]]) -> None:
        """Keep the drop counters other nodes report: name -> {key: [first, last]} while recording."""
        for name, values in statuses:
            keys = UPSTREAM_COUNTERS.get(name, ())
            for k, v in values.items():
                if k not in keys:
                    continue
                try:
                    n = int(float(v))
                except ValueError:
                    continue
                entry = self.upstream.setdefault(name, {}).setdefault(k, [n, n])
                entry[1] = n

    def upstream_delta(self, keys: tuple[str, ...], status: str | None = None) -> int:
        """Sum over statuses (or the one named) of (last - first) of the given counters."""
        return sum(max(0, v[1] - v[0]) for name, d in self.upstream.items() if status in (None, name)
                   for k, v in d.items() if k in keys)

    def _source_counts(self, status: str) -> dict[str, int]:
        """One source's counters over the recording (what its sample counter / frame numbers say)."""
        d = self.upstream.get(status, {})
        out = {k: max(0, d[k][1] - d[k][0]) for k in UPSTREAM_COUNTERS[status] if k in d}
        out["reported"] = bool(d)
        return out

    def losses(self) -> dict:
        """How much was lost where: at the source (its counters) vs between it and the bag."""
        t = self.robot.topics
        daq = self._source_counts(DAQ_STATUS)
        tips = self._source_counts(TIPS_STATUS)
        occluded = tips.get("invalid_frames", 0)
        tension_gaps = self.gaps[t.tension].missing
        frame_gaps = max(0, self.gaps[t.mocap_tips].missing - occluded)
        return {
            "tension": {"at_source": daq.get("lost_samples", 0), "stamp_gaps": tension_gaps,
                        "between_source_and_bag": max(0, tension_gaps - daq.get("lost_samples", 0))},
            "mocap": {"at_source": tips.get("dropped_frames", 0), "occluded": occluded, "stamp_gaps": frame_gaps,
                      "kernel_drops": self.upstream_delta(("kernel_drops",), LINK_STATUS),
                      "between_source_and_bag": max(0, frame_gaps - tips.get("dropped_frames", 0))},
            "bag_not_written": self.writer.lost,
        }

    def _seen(self, stamp: float) -> None:
        self.first_stamp = stamp if self.first_stamp is None else min(self.first_stamp, stamp)
        self.last_stamp = stamp if self.last_stamp is None else max(self.last_stamp, stamp)

    # -- periodic ------------------------------------------------------------------------------
    def tick(self) -> list[SyncPair]:
        """Timer: expire waiting frames, flush the chunk, refresh the state sidecar."""
        pairs = self.sync.expire(time.monotonic())
        self.writer.flush()
        if time.monotonic() - self._last_state >= self.state_period:
            self._last_state = time.monotonic()
            state = self._state_text()
            self.writer.submit(lambda: self._store_state(state))
        return pairs

    def heartbeat(self) -> None:
        """Sidecar `recorder_counts.json`: what the writer had taken per topic, and when (the recorder
        refreshes it every ~50 ms). After a SIGKILL, `tdcr bag recover` bounds the unflushed loss with it:
        at least taken - in the file, at most that plus one heartbeat period of messages.

        One pwrite of a few hundred bytes on a file kept open (no temp file and rename at 20 Hz): a
        process killed by a signal never dies inside the syscall, so the file is a whole record; it is
        padded with spaces to the longest record written, so a shorter one leaves valid JSON."""
        text = json.dumps({"updated": time.time(), "taken": dict(self.writer.taken),   # written or queued
                           "period": self.heartbeat_period}).encode()
        try:
            if self._hb_fd is None:
                self._hb_fd = os.open(self.path / RECORDER_COUNTS, os.O_WRONLY | os.O_CREAT, 0o644)
            self._hb_len = max(self._hb_len, len(text))
            os.pwrite(self._hb_fd, text.ljust(self._hb_len), 0)
        except OSError:
            pass  # the disk is full: the bag writer reports it

    def report(self) -> dict:
        """Everything the recorder knows about losses, as stored in metadata.yaml custom_data."""
        t = self.robot.topics
        s = self.sync.stats
        return {
            "bag": str(self.path),
            "written": dict(self.writer.counts),
            "not_written": self.writer.lost,
            "not_written_by_topic": dict(self.writer.lost_by_topic),
            "write_error": self.writer.error,
            "stamp_gaps": {topic: g.as_dict() for topic, g in self.gaps.items()},
            "daq_counter": self._source_counts(DAQ_STATUS),
            "mocap_frames": self._source_counts(TIPS_STATUS),
            "losses": self.losses(),
            "writer": self.writer.stats(), "take_batch_max": self.take_batch_max,
            "upstream": self.upstream,
            "occluded_frames": self.upstream_delta(OCCLUSION_KEYS),
            "sync": {"topic": t.sync_tension, "max_skew_s": self.sync.max_skew, "frames": s.frames,
                     "invalid": s.invalid, "paired": s.paired, "rejected_skew": s.rejected_skew,
                     "rejected_no_tension": s.rejected_no_tension, "before_tension": s.before_tension,
                     "skew_max_s": round(s.skew_max(), 6), "skew_p99_s": round(s.skew_p99(), 6)},
            "lost_messages": self.lost_messages(),
        }

    def lost_messages(self) -> int:
        """Messages known to be missing: per stream the larger of the source's counter gaps and the stamp
        gaps (with sampling-time stamps a stamp gap is a missing sample), plus those the bag could not take."""
        # The source's counters are read from its 1 Hz diagnostics (their first and last second of the
        # recording are not covered); the stamp gaps cover everything the recorder saw.
        t = self.robot.topics
        tension = max(self.gaps[t.tension].missing, self.upstream_delta(DAQ_LOSS_KEYS))
        occluded = self.upstream_delta(OCCLUSION_KEYS)
        mocap = max(max(0, self.gaps[t.mocap_tips].missing - occluded), self.upstream_delta(MOCAP_DROP_KEYS))
        return tension + mocap + self.writer.lost

    def health(self) -> list[Health]:
        r = self.report()
        sync = r["sync"]
        values = {"bag": r["bag"], "lost_messages": str(r["lost_messages"]),
                  "pairs": str(sync["paired"]), "pairs_rejected_skew": str(sync["rejected_skew"]),
                  "pairs_rejected_no_tension": str(sync["rejected_no_tension"]),
                  "frames_before_tension": str(sync["before_tension"]),
                  "invalid_frames": str(sync["invalid"]), "skew_max_ms": f"{sync['skew_max_s'] * 1e3:.2f}",
                  "not_written": str(r["not_written"])}
        for topic, g in self.gaps.items():
            values[f"missing {topic}"] = str(g.missing)
        for topic, n in self.writer.counts.items():
            values[f"written {topic}"] = str(n)
        if self.writer.failed:
            return [Health("recorder", Health.ERROR, self.writer.error or "write failed", values)]
        if r["lost_messages"] or sync["rejected_skew"]:
            return [Health("recorder", Health.WARN, f"recording {self.path.name}: {r['lost_messages']} lost, "
                           f"{sync['rejected_skew']} pairs over the skew", values)]
        return [Health("recorder", Health.OK, f"recording {self.path.name}", values)]

    def _state_text(self) -> str:
        # `updated` and `state_period` bound what a SIGKILL lost (tdcr.acquisition.recover)
        return json.dumps({"custom_data": {**self.custom, "tdcr.recorder": json.dumps(self.report())},
                           "updated": time.time(), "state_period": self.state_period})

    def _write_state(self) -> None:
        """Sidecar for `tdcr bag recover`: the custom_data as it would be written at close."""
        self._store_state(self._state_text())

    def _store_state(self, state: str) -> None:
        tmp = self.path / f".{RECORDER_STATE}.tmp"
        try:
            tmp.write_text(state)
            os.replace(tmp, self.path / RECORDER_STATE)
        except OSError:
            pass  # the disk is full: the bag writer reports it; the sidecar is a convenience

    def close(self) -> dict:
        """Count waiting frames as unpaired, write metadata, close. Raises BagError if the disk failed."""
        self.sync.flush()
        self.writer.drain()                  # every queued record written: the counts are final
        report = self.report()
        for key, value in self.custom.items():
            self.writer.set_custom(key, value)
        self.writer.set_custom("tdcr.recorder", json.dumps(report))
        try:
            self.writer.close()
        finally:
            self._write_state()
            if self._hb_fd is not None:
                os.close(self._hb_fd)
                self._hb_fd = None
        (self.path / RECORDER_STATE).unlink(missing_ok=True)
        (self.path / RECORDER_COUNTS).unlink(missing_ok=True)
        return report
