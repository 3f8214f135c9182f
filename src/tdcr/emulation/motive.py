"""Emulated OptiTrack Motive: a NatNet 4.1 server on loopback streaming the twin's tips at the camera rate.

It answers NAT_CONNECT with SERVERINFO (host clock 10 MHz, like Windows' QueryPerformanceCounter),
NAT_REQUEST_MODELDEF with the rigid bodies, marker sets and cameras, NAT_ECHOREQUEST with its host clock
(the SDK's clock sync), keeps unicast clients alive on NAT_KEEPALIVE and forgets them after
CLIENT_TIMEOUT. Each frame samples `tips()` at the mid-exposure instant, applies the twin's MocapModel
(noise, occlusion bursts that clear the tracking-valid flag and repeat the last pose, as Motive does),
converts tdcr_base -> mocap_world with the inverse of robot.mocap.world_to_base, and is sent `latency`
later with mid-exposure / camera-data-received / transmit stamps, so a client can recover the exposure.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import MocapError
from tdcr.mocap import encode
from tdcr.mocap.protocol import (
    NATNET_4_1,
    CameraDescription,
    DecodeError,
    FrameSuffix,
    LabeledMarker,
    MarkerSet,
    MarkerSetDescription,
    MessageId,
    RigidBodyDescription,
    RigidBodyPose,
    ServerInfo,
    Version,
)
from tdcr.physics.sensors import MocapModel

log = logging.getLogger(__name__)

CLOCK_FREQUENCY = 10_000_000      # host ticks per second
SYSTEM_LATENCY = 0.005            # s from mid-exposure to transmit (Motive reports a few ms for Flex13 setups)
# Slots a late emulator still catches up (sent back to back, each with its own exposure stamp); a longer
# stall (> 1 s at 120 Hz) skips the slots instead of bursting stale frames. The real Motive runs on a PC
# of its own and sends every camera frame; the emulator shares the host with the whole stack, where
# 0.2 s stalls happen at load 6 on 2 cores (24 slots skipped 27 frames in bench/sync_rate.py there).
MAX_CATCH_UP = 120
CLIENT_TIMEOUT = 10.0             # s without any message before a unicast client is dropped
APP_VERSION = Version(3, 1, 0, 0)  # the Motive release that streams NatNet 4.1
# Markers of each tip's rigid body around its pivot [m] (emulator only; the node uses the pivot pose).


def host_ticks() -> int:
    return time.monotonic_ns() // (1_000_000_000 // CLOCK_FREQUENCY)


@dataclass(frozen=True)
class SentFrame:
    """Ground truth of one sent frame, for tests and benchmarks (local wall-clock times, time.time())."""

    frame_number: int
    exposure_time: float       # s, when tips() was sampled (the mid-exposure instant)
    send_time: float           # s, just before sendto
    proximal: np.ndarray       # (3,) m tdcr_base, true tip
    distal: np.ndarray
    proximal_valid: bool
    distal_valid: bool


class MotiveServer:
    """The emulated Motive. `tips()` returns the current (proximal, distal) tips in tdcr_base [m]."""

    def __init__(self, robot: RobotDescription, *, tips: Callable[[], tuple[np.ndarray, np.ndarray]],
                 local_address: str = "127.0.0.1", command_port: int = 0, data_port: int = 0,
                 multicast: bool = False, multicast_group: str = "239.255.42.99",
                 rng: np.random.Generator | None = None) -> None:
        try:
            loopback = ipaddress.ip_address(local_address).is_loopback
        except ValueError as err:
            raise MocapError(f"emulated Motive: local_address {local_address!r} is not an IPv4 address") from err
        if not loopback:
            raise MocapError(f"the emulated Motive serves loopback only; got local_address {local_address} "
                             f"(use 127.0.0.1, or the real Motive with rig 'real')")
        self.robot = robot
        self.tips = tips
        self.local_address = local_address
        self.multicast = multicast
        self.multicast_group = multicast_group
        self.rate = robot.mocap.rate
        self.rng = rng if rng is not None else np.random.default_rng()
        self.model = MocapModel(robot, self.rng)
        self.latency = SYSTEM_LATENCY
        self.reports_mid_exposure = True   # False: cameras without system-latency support (stamp 0)
        self.version = NATNET_4_1
        t = robot.mocap.world_to_base
        self._r_inv = t.matrix().T                                  # base -> world rotation
        self._t = np.asarray(t.translation)
        self.bodies = robot.mocap.rigid_bodies
        self._command_port, self._data_port = command_port, data_port
        self.sent: deque[SentFrame] = deque(maxlen=int(self.rate * 300))
        self.clients: dict[tuple[str, int], float] = {}             # unicast address -> last heard (monotonic)
        self.counts: dict[str, int] = {"frames": 0, "bad_requests": 0, "tips_errors": 0, "late": 0}
        self.requests: Counter[str] = Counter()                     # requests received, by message name
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._last_frame: bytes | None = None
        self.frame_number = 0

    # ---- lifecycle --------------------------------------------------------------------------------------
    @property
    def command_port(self) -> int:
        return self._command_port

    @property
    def data_port(self) -> int:
        return self._data_port

    @property
    def running(self) -> bool:
        return bool(self._threads)

    def start(self) -> MotiveServer:
        """Bind (the same ports again after a stop) and stream; a restart forgets clients, like Motive."""
        if self._threads:
            return self
        try:
            self._cmd = self._bind(self._command_port)
            self._data = self._bind(self._data_port)
        except OSError as err:
            self._close()
            raise MocapError(f"emulated Motive cannot bind {self.local_address} ports {self._command_port}/"
                             f"{self._data_port}: {err.strerror or err} (another Motive emulator running? use "
                             f"port 0 for ephemeral ports)") from err
        self._command_port = self._cmd.getsockname()[1]
        self._data_port = self._data.getsockname()[1]
        if self.multicast:
            self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.local_address))
            self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)   # never leaves this host
            self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self.clients.clear()
        self.frame_number = 0
        self.model.reset()
        self._stop.clear()
        self._threads = [threading.Thread(target=self._serve_commands, name="motive-commands", daemon=True),
                         threading.Thread(target=self._stream, name="motive-frames", daemon=True)]
        for th in self._threads:
            th.start()
        return self

    def _bind(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.local_address, port))
        return s

    def stop(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads = []
        self._close()

    def _close(self) -> None:
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()
        self._cmd = self._data = None

    def __enter__(self) -> MotiveServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def inject(self, datagram: bytes, *, via: str = "data", to: tuple[str, int] | None = None) -> int:
        """Test hook: send raw bytes from Motive's own `via` ("command" | "data") socket to `to` (default:
        every unicast client, or the multicast group), as if Motive had sent them. Returns datagrams sent."""
        sock = self._cmd if via == "command" else self._data
        if sock is None:
            raise MocapError("emulated Motive is not running")
        targets = [to] if to is not None else self._targets()
        for addr in targets:
            sock.sendto(datagram, addr)
        return len(targets)

    # ---- what Motive describes ----------------------------------------------------------------------
    def server_info(self) -> ServerInfo:
        return ServerInfo("Motive", APP_VERSION, self.version, CLOCK_FREQUENCY, self._data_port, self.multicast,
                          self.multicast_group if self.multicast else "0.0.0.0")

    @staticmethod
    def _marker_names(rb) -> tuple[str, ...]:
        return tuple(f"{rb.name}_{i + 1}" for i in range(len(rb.markers)))

    def model_definitions(self) -> bytes:
        sets, bodies = [], []
        for rb in (self.bodies.proximal, self.bodies.distal):
            names = self._marker_names(rb)
            sets.append(MarkerSetDescription(rb.name, names))
            bodies.append(RigidBodyDescription(rb.name, rb.id, -1, (0.0, 0.0, 0.0),
                                               tuple(tuple(m) for m in rb.markers), (), names))
        base = self.robot.mocap.base_markers
        if base is not None:
            sets.append(MarkerSetDescription(base.marker_set, tuple(m.name for m in base.markers)))
        cams = [CameraDescription(f"Flex13_{i + 1}", (2.0 * np.cos(a), 2.5, 2.0 * np.sin(a)), (0.0, 0.0, 0.0, 1.0))
                for i, a in enumerate(np.linspace(0, 2 * np.pi, 4, endpoint=False))]  # four Flex13 (paper Sec. III)
        return encode.model_definitions(marker_sets=sets, rigid_bodies=bodies, cameras=cams, version=self.version)

    # ---- command channel ------------------------------------------------------------------------------
    def _serve_commands(self) -> None:
        sock = self._cmd
        assert sock is not None
        sock.settimeout(0.05)
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            ticks = host_ticks()
            try:
                self._command(data, addr, ticks)
            except (DecodeError, ValueError, OSError) as err:
                self.counts["bad_requests"] += 1
                log.debug("emulated Motive: bad request from %s: %s", addr, err)

    def _command(self, data: bytes, addr: tuple[str, int], ticks: int) -> None:
        sock = self._cmd
        assert sock is not None
        # Requests are parsed leniently, as Motive does: the SDK samples append a NUL that the size omits.
        if len(data) < 4:
            raise ValueError(f"{len(data)}-byte request")
        message_id, size = struct.unpack_from("<HH", data)
        if len(data) - 4 < size:
            raise ValueError(f"request {message_id} shorter than its header says")
        mid = MessageId(message_id)
        payload = memoryview(data)[4:]
        self.requests[mid.name] += 1
        if mid == MessageId.CONNECT:
            sock.sendto(encode.server_info(self.server_info()), addr)
        elif mid == MessageId.REQUEST_MODELDEF:
            sock.sendto(self.model_definitions(), addr)
        elif mid == MessageId.ECHOREQUEST:
            if len(payload) < 8:
                raise ValueError("short echo request")
            sock.sendto(encode.echo_response(int.from_bytes(payload[:8], "little"), ticks), addr)
        elif mid == MessageId.REQUEST_FRAMEOFDATA:
            if self._last_frame is not None:
                sock.sendto(self._last_frame, addr)
        elif mid == MessageId.REQUEST:
            text = bytes(payload).split(b"\0", 1)[0].decode("utf-8", errors="replace")
            sock.sendto(self._answer(text), addr)
        elif mid == MessageId.DISCONNECT:
            with self._lock:
                self.clients.pop(addr, None)
        elif mid != MessageId.KEEPALIVE:
            self.counts["bad_requests"] += 1
        # A unicast client joins the stream (or stays in it) once its request is answered: a frame sent
        # before SERVERINFO would reach it ahead of the layout it needs (clean-clone CI run 24: one frame
        # rejected as "unversioned").
        if not self.multicast and mid != MessageId.DISCONNECT:
            with self._lock:
                self.clients[addr] = time.monotonic()

    def _answer(self, text: str) -> bytes:
        name = text.split(",", 1)[0]
        if name == "FrameRate":
            return encode.packet(MessageId.RESPONSE, np.float32(self.rate).tobytes())
        if name == "Bitstream":
            return encode.response(f"Bitstream,{self.version.major}.{self.version.minor}")
        return encode.unrecognized_request()

    # ---- frames ---------------------------------------------------------------------------------------
    def _targets(self) -> list[tuple[str, int]]:
        if self.multicast:
            return [(self.multicast_group, self._data_port)]
        now = time.monotonic()
        with self._lock:
            for addr in [a for a, seen in self.clients.items() if now - seen > CLIENT_TIMEOUT]:
                del self.clients[addr]
            return list(self.clients)

    def _stream(self) -> None:
        """Frames on the camera clock: frame k is exposed at slot t0 + k / rate and sent `latency` later.
        A real Motive sends every camera frame, so a late emulator still sends every slot, stamped with
        the slot's own exposure time, back to back until it has caught up; only a stall of more than
        MAX_CATCH_UP slots skips slots (and their frame numbers, counted in counts["late"]), as a Motive
        PC that missed camera frames would."""
        period = 1.0 / self.rate
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            delay = t0 + k * period - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            behind = int((time.monotonic() - (t0 + k * period)) / period)
            if behind > MAX_CATCH_UP:
                self.counts["late"] += behind
                self.frame_number += behind
                k += behind
            self._one_frame(t0 + k * period)
            k += 1

    def _one_frame(self, slot: float | None = None) -> None:
        """Frame of the camera slot at monotonic time `slot` (default: now). The stamps are the slot's;
        the twin is sampled now (the same instant unless the emulator is catching up)."""
        now = time.monotonic()
        slot = now if slot is None else min(slot, now)
        exposure_ticks = int(round(slot * CLOCK_FREQUENCY))
        exposure_time = time.time() - (now - slot)
        try:
            p_true, d_true = (np.asarray(v, dtype=float).reshape(3) for v in self.tips())
        except Exception:  # a failing twin must not stop the camera stream; skip this frame, Motive-like
            self.counts["tips_errors"] += 1
            log.exception("emulated Motive: tips() failed; frame skipped")
            return
        p, d, p_ok, d_ok = self.model.observe(p_true, d_true)
        world = (np.stack([p, d]) - self._t) @ self._r_inv.T                      # (2, 3) m, mocap_world
        self.frame_number += 1
        n = self.frame_number
        marker_sets, bodies, labeled = [], [], []
        for rb, pos, ok in zip((self.bodies.proximal, self.bodies.distal), world, (p_ok, d_ok)):
            markers = pos + np.asarray(rb.markers)       # (k, 3) m, mocap_world (the description's layout)
            marker_sets.append(MarkerSet(rb.name, tuple(tuple(map(float, m)) for m in markers)))
            noise = self.robot.mocap.noise_std
            bodies.append(RigidBodyPose(rb.id, tuple(map(float, pos)), (0.0, 0.0, 0.0, 1.0),
                                        noise if ok else 0.0, 0x01 if ok else 0x00))
            for i, m in enumerate(markers):
                labeled.append(LabeledMarker((rb.id << 16) | (i + 1), tuple(map(float, m)), rb.marker_diameter,
                                             0x04 | (0 if ok else 0x01), noise if ok else 0.0))
        base = self.robot.mocap.base_markers
        if base is not None:
            pts = np.array([m.position for m in base.markers])
            pts = (pts - self._t) @ self._r_inv.T + self.rng.normal(0.0, self.robot.mocap.noise_std, pts.shape)
            marker_sets.append(MarkerSet(base.marker_set, tuple(tuple(map(float, m)) for m in pts)))
        send_at = exposure_ticks / CLOCK_FREQUENCY + self.latency
        wait = send_at - host_ticks() / CLOCK_FREQUENCY
        if wait > 0:
            self._stop.wait(wait)
        mid = exposure_ticks if self.reports_mid_exposure else 0
        received = exposure_ticks + int(0.4 * self.latency * CLOCK_FREQUENCY)
        targets = self._targets()
        send_time, transmit = time.time(), host_ticks()
        suffix = FrameSuffix(timestamp=n / self.rate, mid_exposure_ticks=mid, data_received_ticks=received,
                             transmit_ticks=transmit)
        pkt = encode.frame(n, marker_sets=marker_sets, rigid_bodies=bodies, labeled_markers=labeled,
                           suffix=suffix, version=self.version)
        self._last_frame = pkt
        sock = self._data
        if sock is None:
            return
        for addr in targets:
            try:
                sock.sendto(pkt, addr)
            except OSError as err:   # a vanished unicast client; it is dropped at its timeout
                log.debug("emulated Motive: send to %s failed: %s", addr, err)
        self.counts["frames"] += 1
        self.sent.append(SentFrame(n, exposure_time, send_time, p_true, d_true, p_ok, d_ok))
