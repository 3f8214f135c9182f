"""Trial runner node: plays C/S trials as tension targets on /tdcr/motor/command, marks /tdcr/trial/event.

Thin: `tdcr.acquisition.runner.TrialSequencer` decides targets and phases; this node ticks it at the
mocap rate, publishes, and on stop (Ctrl-C, SIGTERM, end) commands the release tension. Run alone
(`python -m tdcr.nodes.trial_runner --ros-args -p campaign:=demo`) or from `tdcr trial run`, which
composes it with the recorder in one process.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from tdcr.acquisition.runner import Step, TrialSequencer, event_json, select_trials
from tdcr.description import load_robot
from tdcr.errors import TdcrError
from tdcr.interfaces import TrialEvent
from tdcr.nodes.common import EVENT_QOS, SENSOR_QOS, declare, joint_state, now_s
from tdcr.trials import TrialSpec, load_campaign


class TrialRunnerNode(Node):
    def __init__(self, *, trials: list[TrialSpec] | None = None, on_event: Callable[[TrialEvent], None] | None = None,
                 **node_kwargs) -> None:
        super().__init__("tdcr_trial_runner", **node_kwargs)
        self.robot = load_robot(declare(self, "robot", "") or None)
        declare(self, "rig", "sim")
        campaign_name = declare(self, "campaign", "demo")
        payload = float(declare(self, "payload_g", -1.0))          # < 0: the campaign's own payloads
        ids = [i for i in declare(self, "trials", "").split(",") if i]
        settle_s = float(declare(self, "settle_s", 1.0))
        release = float(declare(self, "release_tension", -1.0))    # N, < 0: the first trial's pretension
        self.enable_timeout = float(declare(self, "enable_timeout", 3.0))   # s for /tdcr/motor/enable to appear
        # s for the drives' answer: it reaches this process's executor behind the recorder's sensor streams,
        # and at normal priority next to a SCHED_FIFO sensor path on 2 cores it took over 3 s (stall probe)
        self.enable_answer_timeout = float(declare(self, "enable_answer_timeout", 10.0))
        self.wait_driver = float(declare(self, "wait_driver", 5.0))         # s to wait for a command subscriber
        if trials is None:
            campaign = load_campaign(campaign_name)
            trials = select_trials(campaign, payload_g=payload if payload >= 0 else None, ids=ids or None)
        self.seq = TrialSequencer(self.robot, trials, campaign=campaign_name, settle_s=settle_s,
                                  release_tension=release if release >= 0 else None)
        t = self.robot.topics
        self._names = list(self.robot.tendon_names)
        self.cmd_pub = self.create_publisher(JointState, t.motor_command, SENSOR_QOS)
        self.event_pub = self.create_publisher(String, t.trial_event, EVENT_QOS)
        self._enable = self.create_client(Trigger, self.robot.services.motor_enable)
        self._on_event = on_event
        self.started = False
        self.released = False
        self._timer = None

    # -- bring-up ------------------------------------------------------------------------------
    def start(self, executor=None) -> None:
        """Wait for the motor driver, enable the drives (if the service exists), start the clock.

        `executor`: the one to spin while waiting; None when another thread spins this node
        (tdcr.nodes.runner.run), which then only waits.
        """
        def wait_step() -> None:
            if executor is None:
                time.sleep(0.05)
            else:
                executor.spin_once(timeout_sec=0.05)

        deadline = time.monotonic() + self.wait_driver
        while self.cmd_pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise TdcrError(f"no motor driver subscribes to {self.robot.topics.motor_command} after "
                                f"{self.wait_driver:.0f} s: is the rig up (`tdcr up`)?")
            wait_step()
        if self._enable.wait_for_service(timeout_sec=self.enable_timeout):
            asked = time.monotonic()
            fut = self._enable.call_async(Trigger.Request())
            end = asked + self.enable_answer_timeout
            while not fut.done() and time.monotonic() < end:
                wait_step()
            res = fut.result() if fut.done() else None
            if res is None or not res.success:
                raise TdcrError(f"enabling the drives failed: {res.message if res else 'no answer'}"
                                f"{'' if res else f' within {self.enable_answer_timeout:g} s'}; "
                                f"see /diagnostics, then `tdcr can recover`")
            self.get_logger().info(f"drives enabled (answer after {time.monotonic() - asked:.2f} s)")
        else:
            self.get_logger().warn(f"no {self.robot.services.motor_enable} service: assuming the drives are enabled")
        self.started = True
        self._timer = self.create_timer(1.0 / self.robot.mocap.rate, self._tick)

    @property
    def done(self) -> bool:
        return self.seq.done

    def _tick(self) -> None:
        if not self.seq.done:
            self._apply(self.seq.step(now_s(self)))

    def _apply(self, step: Step) -> None:
        stamp = now_s(self)
        for ev in step.events:   # events first: a phase is marked before its first target goes out
            self.event_pub.publish(String(data=event_json(ev, stamp)))
            if self._on_event is not None:
                self._on_event(ev)
        if step.command is not None:
            self.cmd_pub.publish(joint_state(stamp, self._names, effort=step.command))
        if step.done and self._timer is not None:
            self._timer.cancel()
            self.released = True

    def stop(self, reason: str = "stopped") -> None:
        """Abort (if running) and release every tendon; safe to call more than once."""
        if self.released and self.seq.done:
            return
        self._apply(self.seq.abort(reason))
        self.released = True

    def close(self) -> None:
        if self.started and not self.released:
            self.stop("shutdown")


def run_session(trials: list[TrialSpec], *, campaign: str, robot=None, bag: str | None, out_dir, settle_s: float = 1.0,
                release_tension: float | None = None, max_skew: float = 0.005, wait_driver: float = 10.0) -> dict:
    """`tdcr trial run`: the runner and (unless bag is None) the recorder in one process, with a progress bar.

    Ctrl-C / SIGTERM: the runner releases the tendons, 0.5 s later the recorder closes the bag.
    """
    from rclpy.parameter import Parameter
    from tqdm import tqdm

    from tdcr.nodes.recorder import RecorderNode
    from tdcr.nodes.runner import run

    common = [Parameter("robot", value=str(robot or ""))]
    runner_params = common + [Parameter("campaign", value=campaign), Parameter("settle_s", value=float(settle_s)),
                              Parameter("wait_driver", value=float(wait_driver))]
    if release_tension is not None:
        runner_params.append(Parameter("release_tension", value=float(release_tension)))
    state: dict = {}
    bar = tqdm(total=1, unit="frame", desc=f"{campaign} ({len(trials)} trials)", dynamic_ncols=True)

    def on_event(ev: TrialEvent) -> None:
        if ev.phase == "start":
            bar.set_postfix_str(f"{ev.trial_id} {ev.shape} {ev.payload_g:g} g")

    def build():
        nodes = []
        if bag is not None:
            state["recorder"] = RecorderNode(parameter_overrides=common + [
                Parameter("bag", value=bag), Parameter("out_dir", value=str(out_dir)),
                Parameter("max_skew", value=float(max_skew))])
            nodes.append(state["recorder"])
        state["runner"] = TrialRunnerNode(trials=trials, on_event=on_event, parameter_overrides=runner_params)
        bar.total = state["runner"].seq.total
        nodes.append(state["runner"])
        return nodes

    def until() -> bool:
        runner = state["runner"]
        if not runner.started:
            if "recorder" in state:   # the recorder should hear the first event (EVENT_QOS keeps it anyway)
                end = time.monotonic() + 5.0
                while runner.event_pub.get_subscription_count() == 0 and time.monotonic() < end:
                    time.sleep(0.05)
                # ... and be receiving the sensor streams: discovery between a new process and the rig
                # can take seconds on a busy host, and a trial started before would go unrecorded.
                counts = state["recorder"].rec.writer.counts
                topics = (runner.robot.topics.tension, runner.robot.topics.mocap_tips)
                end = time.monotonic() + 15.0
                while not all(counts.get(t, 0) for t in topics) and time.monotonic() < end:
                    time.sleep(0.05)
            runner.start()          # run() spins the nodes in its executor thread meanwhile
        bar.n = runner.seq.progress
        bar.refresh()
        return runner.done

    def finish(_nodes) -> None:
        runner = state["runner"]
        state["interrupted"] = not runner.done
        if state["interrupted"]:
            runner.stop("interrupted")          # tendons released first, then the bag closes
        time.sleep(0.5)                          # the executor still spins: the release and last pairs arrive
        bar.n = runner.seq.progress
        bar.close()

    try:
        run(build, argv=["tdcr"], finish=finish, until=until, quiesce=lambda: _handled(state),
            name="trial", reraise=True)
    except TdcrError:
        bar.close()
        raise
    rec = state.get("recorder")
    return {"completed": list(state["runner"].seq.completed), "interrupted": bool(state.get("interrupted")),
            "bag": str(rec.rec.path) if rec is not None else None,
            "record_error": rec.failure if rec is not None else None}     # messages lost to the disk


def _handled(state: dict) -> int:
    """What run() waits on to go quiet: the recorder's stop progress (0 without a recorder)."""
    from tdcr.nodes.recorder import StopProgress

    rec = state.get("recorder")
    if rec is None:
        return 0
    if "stop_progress" not in state:
        state["stop_progress"] = StopProgress([rec])
    return state["stop_progress"]()


def main(argv=None) -> int:
    from tdcr.nodes.runner import run

    holder: list[TrialRunnerNode] = []

    def build():
        holder.append(TrialRunnerNode())
        return holder

    def finish(_nodes):
        node = holder[0]
        if not node.done:
            node.stop("interrupted")
        time.sleep(0.5)          # the executor still spins: the release command and last events go out

    def until() -> bool:
        node = holder[0]
        if not node.started:
            node.start()
        return node.done

    return run(build, argv=argv, finish=finish, until=until)


if __name__ == "__main__":
    raise SystemExit(main())
