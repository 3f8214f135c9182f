"""The emulated rig: six CiA 402 drives and the load-cell DAQ on a python-can `virtual` bus, the
digital twin turning their tensions into tip positions, and an emulated Motive streaming the tips.

Threads (keep the per-frame work small: the whole stack shares 2 cores):
- the emulator's CAN receive thread (canopen Network / python-can Notifier): SDO, NMT, RPDOs, SYNC
  -> TPDOs of the drives;
- `tick` at loadcells.rate (240 Hz): drive physics step, due heartbeats;
- the DAQ's own sampler thread at loadcells.rate on its emulated crystal (EmulatedDaq);
- `twin` at mocap.rate (120 Hz): DigitalTwin.update(actuator tensions, t=now), skipped while the
  tensions have not changed (a robot at rest costs no solve; a creeping one is re-solved every
  CREEP_RESOLVE_PERIOD);

The robot is the rig's as-built one (tdcr.emulation.asbuilt.build_emulated_robot: twin profile of the
rig settings), which makes the twin, the load-cell errors, the tip marker offsets and the tendons'
stiffness and path feedback.
- MotiveServer's own 120 Hz thread reading `tips()` (the last twin state, a cheap copy).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np

from tdcr.description import RobotDescription
from tdcr.emulation.asbuilt import build_emulated_robot
from tdcr.emulation.daq import CLOCK_RANK, EmulatedDaq
from tdcr.emulation.drive import EmulatedDrive
from tdcr.emulation.network import EmulatorNetwork
from tdcr.errors import CanError, PhysicsError
from tdcr.interfaces import Health
from tdcr.rate import rank_this_thread, run_at_fixed_rate
from tdcr.rig import RigSettings, load_rig

log = logging.getLogger(__name__)

TWIN_MIN_CHANGE = 1e-4     # N: tensions closer than this to the last solved ones reuse its shape
CREEP_RESOLVE_PERIOD = 0.1  # s: a creeping twin (shortest retardation time ~2 s) is re-solved this often at rest


class _Loop:
    """A fixed-rate thread with absolute deadlines; records intervals and its own CPU time."""

    def __init__(self, name: str, rate: float, body, *, rank: int = 0) -> None:
        self.name, self.period, self._body = name, 1.0 / rate, body
        self.rank = rank                 # above the process's SCHED_FIFO priority (tdcr.rate.rank_this_thread)
        self.intervals: deque[float] = deque(maxlen=2000)
        self.cpu = 0.0
        self.runs = 0
        self.late = 0
        self._last = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"tdcr-rig-{name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        if self.rank:
            rank_this_thread(self.rank)
        self._last = time.monotonic()
        run_at_fixed_rate(self.period, self._once, self._stop, on_late=self._fell_behind)

    def _fell_behind(self) -> None:
        self.late += 1

    def _once(self) -> None:
        now = time.monotonic()
        dt = now - self._last
        if self.runs:
            self.intervals.append(dt)
        self._last = now
        cpu_start = time.thread_time()
        try:
            self._body(now, dt)
        except Exception:
            log.exception("emulated rig loop %s", self.name)
        self.cpu += time.thread_time() - cpu_start
        self.runs += 1

    def stats(self) -> dict[str, float]:
        iv = np.asarray(self.intervals)
        rate = float(1.0 / iv.mean()) if iv.size else 0.0
        return {f"{self.name}_rate_hz": rate, f"{self.name}_jitter_ms": float(iv.std() * 1e3) if iv.size else 0.0,
                f"{self.name}_cpu_s": self.cpu, f"{self.name}_late": float(self.late)}


class EmulatedRig:
    """The twin's CAN side plus the emulated Motive. `start()`, then CAN nodes on `channel`; `stop()`."""

    def __init__(self, robot: RobotDescription, rig: RigSettings | None = None, *, channel: str | None = None,
                 payload_kg: float = 0.0, seed: int | None = 0, twin: bool = True, noise: bool = True,
                 mocap: bool = True, mocap_ports: tuple[int, int] | None = None,
                 twin_process: bool = False) -> None:
        """`twin_process`: solve the twin in a worker process (`TwinProcess`), so a solve never holds
        this interpreter's lock (what `sim_rig` uses); False solves in the rig's twin thread."""
        from tdcr.can.bus import SOFTWARE_INTERFACES, open_bus

        self.robot = robot
        self.rig = rig or load_rig("sim")
        if self.rig.can.interface not in SOFTWARE_INTERFACES:
            raise CanError(f"the emulated rig runs on a software CAN bus ({', '.join(SOFTWARE_INTERFACES)}), "
                           f"not {self.rig.can.interface}; use --rig sim or --rig sim_multiprocess")
        self.channel = channel or self.rig.can.channel
        self.rng = np.random.default_rng(seed)
        # opened first, so on tdcr_loopback the devices' process is the hub (the wire dies with the devices)
        self.bus = open_bus(self.rig.can, channel=self.channel)
        self.network = EmulatorNetwork(self.bus)
        self.drives = [EmulatedDrive(robot, i, self.network) for i in range(robot.n_tendons)]
        self.asbuilt = build_emulated_robot(robot, self.rig)
        model = self.asbuilt.make_loadcells(self.rng) if noise else None
        self.daq = EmulatedDaq(robot, self.network, self.tensions, model=model)
        self.twin = None
        self._tips = (np.array([0.0, 0.0, robot.segment_lengths[0]]), np.array([0.0, 0.0, robot.total_length]))
        if twin:
            # Solve once before anything streams: the first solve JIT-compiles the twin's kernels (about
            # 15 s on a fresh checkout, then cached), and until it returns the mocap would show a straight
            # robot whatever the tendons do.
            # The as-built twin, seen through the rig's markers (ObservedTwin): in a worker process so a
            # solve never holds this interpreter's lock, or in the rig's twin thread.
            from tdcr.emulation.twin_process import ObservedTwin, TwinProcess, asbuilt_twin
            if twin_process:
                self.twin = TwinProcess(asbuilt_twin, payload_kg=payload_kg, nominal=robot,
                                        asbuilt=self.asbuilt.as_dict())
                first = self.twin.start(self.tensions())
            else:
                self.twin = ObservedTwin(self.asbuilt, self.asbuilt.make_twin(payload_kg=payload_kg))
                first = self.twin.update(self.tensions(), t=time.monotonic())
            self.asbuilt.configure_drives(self.drives)
            self._tips = (first.proximal_tip.copy(), first.distal_tip.copy())
        self._solved: np.ndarray | None = None
        self._solved_at = 0.0
        self.twin_errors = 0
        self.twin_solves = 0
        self.twin_time: deque[float] = deque(maxlen=2000)
        self.last_twin_error = ""
        self.residual = 0.0
        self.motive = None
        if mocap:
            from tdcr.emulation.motive import MotiveServer
            cmd, data = mocap_ports if mocap_ports is not None else (self.rig.mocap.command_port,
                                                                     self.rig.mocap.data_port)
            self.motive = MotiveServer(robot, tips=self.tips, local_address=self.rig.mocap.local_address,
                                       command_port=cmd, data_port=data, multicast=self.rig.mocap.multicast,
                                       multicast_group=self.rig.mocap.multicast_group, rng=self.rng)
        # the devices' own clock (drives, DAQ sampling): CLOCK_RANK above the process's priority
        self._tick = _Loop("tick", robot.loadcells.rate, self._tick_body, rank=CLOCK_RANK)
        self._twin_loop = _Loop("twin", robot.mocap.rate, self._twin_body)
        self.running = False
        self._t_start = 0.0
        self._cpu_start = 0.0

    # -- physics and sensors ------------------------------------------------------------------
    def tensions(self) -> np.ndarray:
        """(n,) N, true actuator-side tensions (the drives' spring model)."""
        return np.array([d.tension for d in self.drives])

    def tips(self) -> tuple[np.ndarray, np.ndarray]:
        """(proximal, distal) tips [m] in tdcr_base of the last twin state."""
        p, d = self._tips
        return p.copy(), d.copy()

    def set_payload(self, kg: float) -> None:
        if self.twin is not None:
            self.twin.set_payload(kg)
            self._solved = None            # re-solve at the next twin tick

    def _tick_body(self, now: float, dt: float) -> None:
        dt = min(dt, 4 * self._tick.period) if dt > 0 else self._tick.period
        for d in self.drives:
            d.step(dt)
        self.network.run_periodic(now)

    def _twin_body(self, now: float, dt: float) -> None:
        if self.twin is None:
            return
        t = self.tensions()
        if self._solved is not None and np.max(np.abs(t - self._solved)) < TWIN_MIN_CHANGE and not (
                self.twin.time_dependent and now - self._solved_at >= CREEP_RESOLVE_PERIOD):
            return
        t0 = time.perf_counter()
        self._solved_at = now
        try:
            state = self.twin.update(t, t=now)
        except PhysicsError as err:
            self.twin_errors += 1
            self.last_twin_error = str(err)
            self._solved = t                   # do not retry the same load every tick
            return
        finally:
            self.twin_time.append(time.perf_counter() - t0)
        self.twin_solves += 1
        self._solved = t
        self.residual = float(state.residual)
        self._tips = (state.proximal_tip.copy(), state.distal_tip.copy())
        self.asbuilt.feed_path(self.drives, state)

    # -- fault injection ----------------------------------------------------------------------
    def silence(self, on: bool = True) -> None:
        """No frame leaves the rig (drives and DAQ): an unplugged cable / dead bus."""
        self.network.silent = on

    def mute_heartbeat(self, index: int, on: bool = True) -> None:
        cob = 0x700 + self.drives[index].node_id
        (self.network.muted.add if on else self.network.muted.discard)(cob)

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> EmulatedRig:
        if self.running:
            return self
        self.network.connect()
        for d in self.drives:
            d.power_on()
        # the twin's first solve (and a numba compile) runs in its own thread: the CAN side comes up at once
        self._t_start, self._cpu_start = time.monotonic(), time.process_time()
        self._tick.start()
        self.daq.start()                   # samples on its own (emulated) crystal, see emulation/daq.py
        self._twin_loop.start()
        if self.motive is not None:
            self.motive.start()
        self.running = True
        return self

    def stop(self) -> None:
        if self.motive is not None:
            self.motive.stop()
        self._tick.stop()
        self.daq.stop()
        self._twin_loop.stop()
        if self.network.bus is not None:
            try:
                self.network.disconnect()
            except Exception:
                log.exception("closing the emulated rig's bus")
        close = getattr(self.twin, "close", None)
        if close is not None:
            close()
        self.running = False

    def __enter__(self) -> EmulatedRig:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def mocap_ports(self) -> tuple[int, int] | None:
        return (self.motive.command_port, self.motive.data_port) if self.motive is not None else None

    def stats(self) -> dict[str, float]:
        """Rates, jitter and CPU of the rig's loops; process CPU share since start (all threads)."""
        wall = max(time.monotonic() - self._t_start, 1e-9)
        tt = np.asarray(self.twin_time)
        out = {**self._tick.stats(), **self._twin_loop.stats(),
               "twin_solves": float(self.twin_solves), "twin_errors": float(self.twin_errors),
               "twin_solve_ms_mean": float(tt.mean() * 1e3) if tt.size else 0.0,
               "twin_solve_ms_max": float(tt.max() * 1e3) if tt.size else 0.0,
               "daq_samples": float(self.daq.sent), "frames_sent": float(self.network.sent),
               "frames_suppressed": float(self.network.suppressed),
               "rig_loops_cpu_percent": 100.0 * (self._tick.cpu + self._twin_loop.cpu) / wall,
               "process_cpu_percent": 100.0 * (time.process_time() - self._cpu_start) / wall}
        if self.motive is not None:
            out["mocap_frames"] = float(self.motive.counts.get("frames", 0))
        return out

    def health(self) -> list[Health]:
        st = self.stats()
        values = {k: f"{v:.2f}" for k, v in st.items()}
        values["channel"] = str(self.channel)
        values["twin_profile"] = f"{self.asbuilt.profile.name} (as-built seed {self.asbuilt.seed})"
        values["daq_rate_hz_nominal"] = f"{self.robot.loadcells.rate:.1f}"
        if self.twin is not None:
            values["payload_kg"] = f"{self.twin.payload_kg:.3f}"
            values["residual"] = f"{self.residual:.2e}"
        if self.last_twin_error:
            values["last_twin_error"] = self.last_twin_error
        level = Health.OK if self.running else Health.STALE
        msg = "running" if self.running else "stopped"
        if self.network.silent:
            level, msg = Health.WARN, "silenced (fault injection)"
        elif self.twin_errors:
            level, msg = Health.WARN, f"{self.twin_errors} twin solves failed (last shape kept)"
        return [Health("emulated rig", level, msg, values)]
