"""The simulator device process: the whole simulated rig (robot, eye, microscope) served on Zenoh.

`SimRig` is the rig without the network: one `step()` integrates the robot, runs the needle–tissue physics,
renders a frame when one is due and builds the truth record. `SimServer` puts it on the keys of docs/design.md:
publishes frame / robot_state / sim_truth, serves robot_description / camera_info / sim_control, and
subscribes to robot_command and estop. Lockstep (default): one step per command whose seq equals the
current state seq; real time: a wall-clock loop at 60 Hz. See docs/sim.md for the protocol.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import zenoh
from numpy.typing import NDArray

from rvc_bt.errors import UsageError
from rvc_bt.log import get_logger
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber, serve, serve_requests
from rvc_bt.transport.codec import CameraInfo, EStop, Frame, JsonMessage, RobotCommand, RobotState
from rvc_bt.transport.frame_payload import FramePayload
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session
from sim.clock import CONTROL_PERIOD_S, FRAME_RATE_HZ, LockstepClock, RealtimeClock
from sim.motion import EyeMotion
from sim.robot import SimRobot
from sim.scene import EyeScene, make_scene
from sim.shallow_copy import shallow_copy
from sim.tissue import TissueModel, TissueStep
from sim.truth import TruthMetrics, truth_record

Array = NDArray[np.float64]
SHAFT_RADIUS_M = 55e-6
TIP_RADIUS_M = 7.5e-6
REPUBLISH_PERIOD_S = 0.2
_log = get_logger("sim.server")


@dataclass
class StepOutput:
    """What one step produced, ready to publish (frame first, then truth, then state)."""

    frame: Frame | None
    truth: JsonMessage
    state: RobotState
    frame_payload: bytearray | None = None  # the frame's wire payload, drawn in place (SimRig frame_payloads)


class SimRig:
    """Scene + robot + tissue + renderer + eye motion for one seed; deterministic for seed and commands.

    `frame_payloads` (the server's rig): frames are drawn straight into two alternating wire payloads
    (`FramePayload`, by frame seq parity), so publishing one copies no image; a frame's image is then a
    live view that frame seq + 2 overwrites: publish it (or copy it) before rendering two frames more.
    """

    def __init__(self, seed: int, motion: EyeMotion | None = None, render: bool = True,
                 frame_payloads: bool = False) -> None:
        self.seed = int(seed)
        self.motion = motion or EyeMotion()
        self.scene: EyeScene = make_scene(self.seed)
        self.camera = self.scene.camera
        self.robot = SimRobot()
        self.tissue = TissueModel(self.scene, self.seed)
        self.renderer: Any = None
        if render:  # imported here so a physics-only rig (render=False) skips the renderer entirely
            from sim.render import MicroscopeRenderer
            self.renderer = MicroscopeRenderer(self.scene)
        self._payloads: tuple[FramePayload, FramePayload] | None = None
        if render and frame_payloads:
            cam = self.camera
            self._payloads = (FramePayload(cam.width_px, cam.height_px), FramePayload(cam.width_px, cam.height_px))
        self.metrics = TruthMetrics()
        self.step_index = 0
        self.frame_seq = -1
        self.ignored_commands = 0
        self._physics, self._tip_m, self._offset_m = self._physics_at(0.0, 0.0)

    def _physics_at(self, t_sim_s: float, stamp_s: float) -> tuple[TissueStep, Array, Array]:
        offset = self.motion.offset_m(t_sim_s)
        needle = self.robot.needle()
        physics = self.tissue.step(needle.tip_m - offset, stamp_s, tip_axis=needle.tip_m - needle.elbow_m)
        return physics, physics.tip_m + offset, offset

    def camera_info(self) -> CameraInfo:
        """What the camera serves: resolution, px/mm, nominal frame rate."""
        cam = self.camera
        return CameraInfo(width=cam.width_px, height=cam.height_px, px_per_mm=cam.px_per_mm,
                          frame_rate_hz=FRAME_RATE_HZ, name="sim-microscope")

    def state(self, stamp_s: float) -> RobotState:
        """The robot state as published (seq = steps done)."""
        r = self.robot
        return RobotState(seq=self.step_index, stamp_s=float(stamp_s), q=tuple(r.q.tolist()),
                          dq=tuple(r.dq.tolist()), mode=r.mode, last_command_seq=r.last_command_seq,
                          rejected_commands=r.rejected_commands + self.ignored_commands)

    def render_frame(self, stamp_s: float, t_sim_s: float) -> Frame | None:
        """Render the current needle into a frame (next frame seq); None when rendering is off."""
        if self.renderer is None:
            return None
        from sim.render import NeedleRenderState

        needle = self.robot.needle()
        physics = self._physics
        self.frame_seq += 1
        cam = self.camera
        slot = self._payloads[self.frame_seq % 2] if self._payloads is not None else None
        out = slot.start(self.frame_seq, float(stamp_s), cam.px_per_mm) if slot is not None else None
        image = self.renderer.render(
            NeedleRenderState(holder_m=needle.holder_m, elbow_m=needle.elbow_m, tip_m=self._tip_m,
                              shaft_radius_m=SHAFT_RADIUS_M, tip_radius_m=TIP_RADIUS_M,
                              tip_in_lumen=physics.tip_in_lumen, indentation=physics.indentation,
                              tip_length_m=float(np.linalg.norm(needle.tip_m - needle.elbow_m)),
                              bow_side=physics.bow_side),
            self.frame_seq, retina_offset_m=self._offset_m if self.motion.enabled else None, out=out)
        if slot is not None:
            return slot.frame()
        return Frame(seq=self.frame_seq, stamp_s=float(stamp_s), width=cam.width_px, height=cam.height_px,
                     encoding="bgr8", px_per_mm=cam.px_per_mm, image=image)

    def truth(self, stamp_s: float) -> JsonMessage:
        """The truth record of the current step."""
        needle = self.robot.needle()
        u, v = self.camera.project_xy(float(self._tip_m[0]), float(self._tip_m[1]))
        return JsonMessage(kind="truth", data=truth_record(
            step=self.step_index, stamp_s=float(stamp_s), frame_seq=self.frame_seq, tip_m=self._tip_m,
            nominal_tip_m=needle.tip_m, tip_px=(u, v), physics=self._physics, rcm_error_m=needle.rcm_error_m,
            eye_offset_m=self._offset_m, metrics=self.metrics))

    def initial(self, stamp_s: float) -> StepOutput:
        """Outputs of step 0 (before any command): frame 0, truth and state 0."""
        frame = self.render_frame(stamp_s, 0.0)
        return StepOutput(frame=frame, truth=self.truth(stamp_s), state=self.state(stamp_s),
                          frame_payload=self._payload_of(frame))

    def step(self, now_s: float, next_stamp_s: float, frame_due: bool) -> StepOutput:
        """Integrate one control period from `now_s`; outputs stamped `next_stamp_s` (the step's end)."""
        self.robot.step(now_s)
        self.step_index += 1
        t_sim = self.step_index * CONTROL_PERIOD_S
        self._physics, self._tip_m, self._offset_m = self._physics_at(t_sim, next_stamp_s)
        needle = self.robot.needle()
        self.metrics.update(needle.tip_m - self._offset_m, self._physics, next_stamp_s, needle.rcm_error_m)
        frame = self.render_frame(next_stamp_s, t_sim) if frame_due else None
        return StepOutput(frame=frame, truth=self.truth(next_stamp_s), state=self.state(next_stamp_s),
                          frame_payload=self._payload_of(frame))

    def _payload_of(self, frame: Frame | None) -> bytearray | None:
        """The wire payload `frame` was drawn into, or None (no frame, or frames are not drawn in place)."""
        if frame is None or self._payloads is None:
            return None
        slot = self._payloads[frame.seq % 2]
        return slot.payload if frame.image is slot.image else None

    def clone(self) -> SimRig:
        """A copy to step without touching this rig: its mutable state (robot, tissue, metrics, counters,
        step and frame seqs) copied. Shared, as a step never changes them: the scene, renderer, eye motion,
        robot model and vein geometry (the renderer's reuse cache is keyed by every input of the drawing,
        so whatever it holds the pixels are the same), and the last step's results (physics, tip, eye
        offset, the robot's needle points and accepted commands), which a step replaces, never edits."""
        twin = shallow_copy(self)
        twin.robot, twin.tissue, twin.metrics = self.robot.clone(), self.tissue.clone(), self.metrics.clone()
        return twin

    def scene_info(self, n_goals: int) -> dict[str, Any]:
        """Vein geometry and goal candidates for evaluation (the sim_control "scene" reply)."""
        rng = np.random.default_rng([self.seed, 0x60A1])
        return {
            "seed": self.seed,
            "veins": [{"centreline_m": np.asarray(v.centreline_m).tolist(),
                       "radius_m": np.asarray(v.radius_m).reshape(-1).tolist(),
                       "puncture_force_n": float(v.puncture_force_n),
                       "wall_thickness_m": float(v.wall_thickness_m)} for v in self.scene.veins],
            "goal_candidates_px": [list(g) for g in self.scene.goal_candidates_px(n_goals, rng)],
            "trocar_m": [float(x) for x in self.robot.description.trocar_m],
        }


@dataclass
class SimConfig:
    """How the device runs: seed, clock, eye motion, transport."""

    seed: int = 0
    realtime: bool = False
    motion: EyeMotion = field(default_factory=EyeMotion)
    transport: TransportConfig = field(default_factory=TransportConfig)
    render: bool = True
    # Lockstep: compute the next step while the client works on this one (see SimServer). Off only to
    # compare against the serial path: RVC_SIM_PIPELINE=0 in the environment of `python -m sim`.
    pipeline: bool = field(default_factory=lambda: os.environ.get("RVC_SIM_PIPELINE", "1") != "0")


class SimServer:
    """The device process's main object: `run()` blocks until `stop()` (or SIGINT/SIGTERM via `main`).

    Lockstep steps run in the Zenoh thread that delivers the command (no hand-over to another thread: a
    round trip costs two thread wake-ups less); e-stop and reset apply in their own callbacks. `_lock`
    serializes all of them, and each step publishes its truth, state and frame before it lets go, so no
    other thread can slip a message in between. The main thread only republishes while idle (and runs the
    real-time loop).

    Pipelining (lockstep, `SimConfig.pipeline`): with one step of device latency, step k+1 → k+2
    integrates command k and only queues command k+1, so its physics, frame and truth are known as soon
    as state k+1 is out. Right after publishing it, the same callback runs that step on a clone of the
    rig (`_ahead`) while the client works on step k+1; command k+1 is then checked against the
    published rig as before, submitted into the clone as if it had come before the step
    (`SimRobot.submit_late`), and the kept frame and truth go out with a state rebuilt after it.
    `self.rig` is always the published rig (what `status` reports); anything else that changes it
    (e-stop, reset, a rejected foreign command) drops the clone first and computes it again after.
    """

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.keys = Keys(config.transport.ns)
        self.clock: LockstepClock = RealtimeClock() if config.realtime else LockstepClock()
        # Guards the rig, the clock and the publishers between the Zenoh callback threads and the main
        # thread; held while publishing so a step's truth, state and frame go out together, in that order.
        self._lock = threading.Lock()
        self.rig = SimRig(config.seed, config.motion, config.render, frame_payloads=True)
        self._stop = threading.Event()
        self._serving = False  # set (under the lock) once step 0 is out; cleared before closing
        self.session: zenoh.Session | None = None
        self._closables: list[Any] = []
        self._last_frame: Frame | None = None
        self._last_state: RobotState | None = None
        self._last_publish_s = time.monotonic()
        self._early: list[RobotCommand | EStop] = []  # what arrived before step 0 was out: applied after it
        self._pipeline = config.pipeline and not config.realtime
        self._ahead: tuple[SimRig, StepOutput] | None = None  # the next step, run before its command came

    # -- Zenoh callbacks (other threads) ----------------------------------------------------------------

    def _on_input(self, item: RobotCommand | EStop) -> None:
        """The callback of both the command and the e-stop keys: apply at once, or keep it for after step 0."""
        with self._lock:
            if self._serving:
                self._apply(item)
            elif self._last_state is None:
                self._early.append(item)

    def _apply(self, item: RobotCommand | EStop) -> None:
        """Apply a command or an e-stop. Caller holds `_lock`."""
        if isinstance(item, EStop):
            self._apply_estop(item)
        else:
            self._apply_command(item)

    def _apply_command(self, command: RobotCommand) -> None:
        """Lockstep: step once on the current step's command and publish; real time: queue it for the
        next tick. Caller holds `_lock`."""
        rig = self.rig
        if self.config.realtime:
            rig.robot.submit(command)  # acts from the next tick, with the same checks
            return
        if command.seq != rig.step_index:
            rig.ignored_commands += 1  # stale, duplicate or from the future: not this step's
            if self._ahead is not None:
                self._ahead[0].ignored_commands += 1  # a counter only: the step is the same
            return
        if rig.robot.is_foreign(command):
            self._ahead = None  # the rejection is counted in the published state: step from it again
            rig.robot.submit(command)  # rejected, counted and logged by the robot; never steps the rig
            self._step_ahead()
            return
        ahead, self._ahead = self._ahead, None
        if ahead is None:
            rig.robot.submit(command)
            now = self.clock.now_s()
            self.clock.advance()
            out = rig.step(now, self.clock.now_s(), self.clock.frame_due())
        else:
            stepped, early = ahead
            stepped.robot.submit_late(command, rig.robot.clock_s)
            self.clock.advance()
            self.rig = stepped
            out = StepOutput(frame=early.frame, truth=early.truth, state=stepped.state(early.state.stamp_s),
                             frame_payload=early.frame_payload)
        self._publish(out)
        self._step_ahead()

    def _step_ahead(self) -> None:
        """Pipelining: run the next step on a clone of the (just published) rig and keep its outputs for
        the command that completes it. Caller holds `_lock`."""
        if not self._pipeline:
            return
        rig = self.rig.clone()
        clock = shallow_copy(self.clock)
        now = clock.now_s()
        clock.advance()
        self._ahead = (rig, rig.step(now, clock.now_s(), clock.frame_due()))

    def _apply_estop(self, estop: EStop) -> None:
        """Latch or release at once and re-publish the state (same seq, new mode). Caller holds `_lock`."""
        assert self._last_state is not None
        self._ahead = None  # it was stepped without this e-stop state
        self.rig.robot.set_estop(estop.engaged)
        state = self.rig.state(self._last_state.stamp_s)
        _log.warning("e-stop", engaged=estop.engaged, source=estop.source)
        self._pub_state.put(state)
        self._last_state = state
        self._last_publish_s = time.monotonic()
        self._step_ahead()

    def _status(self) -> dict[str, Any]:
        rig = self.rig
        return {"step": rig.step_index, "stamp_s": self.clock.now_s(), "sim_time_s": self.clock.sim_time_s(),
                "seed": rig.seed, "mode": rig.robot.mode, "realtime": self.config.realtime,
                "frame_seq": rig.frame_seq, "rejected_commands": rig.robot.rejected_commands,
                "ignored_commands": rig.ignored_commands,
                "malformed": {name: sub.errors for name, sub in self._subscribers.items()},
                "opencv_threads": int(cv2.getNumThreads()),  # 1 unless OPENCV_FOR_THREADS_NUM says (opencv_threads)
                "motion": {"amplitude_m": rig.motion.amplitude_m, "frequency_hz": rig.motion.frequency_hz}}

    def _control(self, request: JsonMessage) -> JsonMessage:
        op = request.data.get("op")
        if op == "status":
            with self._lock:
                return JsonMessage(kind="sim_control", data=self._status())
        if op == "scene":
            n = request.data.get("n", 20)
            if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 1000:
                raise UsageError(f"sim_control scene: 'n' must be an integer in 0..1000, got {n!r}")
            with self._lock:
                return JsonMessage(kind="sim_control", data=self.rig.scene_info(n))
        if op == "reset":
            seed = request.data.get("seed", self.rig.seed)
            if not isinstance(seed, int) or isinstance(seed, bool):
                raise UsageError(f"sim_control reset: 'seed' must be an integer, got {seed!r}")
            rig = SimRig(seed, self.config.motion, self.config.render, frame_payloads=True)  # ~0.3 s: unlocked
            with self._lock:
                if not self._serving:
                    raise UsageError("sim_control reset: the simulator is shutting down")
                self._last_frame = None
                self._ahead = None
                self.rig = rig
                self.clock.reset()
                self._publish(rig.initial(self.clock.now_s()))
                status = self._status()
                self._step_ahead()
            _log.info("reset", seed=seed)
            return JsonMessage(kind="sim_control", data=status)
        raise UsageError(f"sim_control: unknown op {op!r} (expected 'status', 'scene' or 'reset')")

    # -- publishing -------------------------------------------------------------------------------------

    def _publish(self, out: StepOutput) -> None:
        """Lockstep: truth, state, frame, in that order (the small state first: docs/sim.md). Real time:
        the frame first, as a camera's frame is already there when a real-time executive ticks on the
        state and takes the latest frame. Caller holds `_lock`."""
        if self.config.realtime and out.frame is not None:
            self._put_frame(out)
        self._pub_truth.put(out.truth)
        self._pub_state.put(out.state)
        self._last_state = out.state
        if not self.config.realtime and out.frame is not None:
            self._put_frame(out)
        self._last_publish_s = time.monotonic()

    def _put_frame(self, out: StepOutput) -> None:
        """Put a step's frame: its payload as drawn when the rig drew it in place (no copy), else encoded.
        It stays the frame repeated while idle: the rig overwrites its payload only two frames later."""
        assert out.frame is not None
        if out.frame_payload is not None:
            self._pub_frame.put_raw(out.frame_payload)
        else:
            self._pub_frame.put(out.frame)
        self._last_frame = out.frame

    def _open(self) -> None:
        self.session = session = open_session(self.config.transport)
        keys = self.keys
        # All three express and of one priority: one queue, so they arrive in the order put (truth, state,
        # frame: docs/sim.md).
        # Never dropped under congestion: a lockstep client waits for each of them (TypedPublisher). In real
        # time a frame may be dropped rather than let a slow viewer hold up the clock.
        lockstep = not self.config.realtime
        self._pub_frame = TypedPublisher(session, keys.frame, express=True, reliable_delivery=lockstep)
        self._pub_truth = TypedPublisher(session, keys.sim_truth, express=True, reliable_delivery=True)
        self._pub_state = TypedPublisher(session, keys.robot_state, express=True, reliable_delivery=True)
        self._subscribers: dict[str, TypedSubscriber[Any]] = {
            "robot_command": TypedSubscriber(session, keys.robot_command, RobotCommand, self._on_input),
            "estop": TypedSubscriber(session, keys.estop, EStop, self._on_input),
        }
        description = self.rig.robot.description
        camera_info = self.rig.camera_info()
        self._closables = [
            self._pub_frame, self._pub_truth, self._pub_state, *self._subscribers.values(),
            _Undeclare(serve(session, keys.robot_description, lambda: description)),
            _Undeclare(serve(session, keys.camera_info, lambda: camera_info)),
            _Undeclare(serve_requests(session, keys.sim_control, JsonMessage, self._control)),
        ]

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        with self._lock:  # a callback in flight finishes its step first; later ones see _serving False
            self._serving = False
        for item in reversed(self._closables):
            try:
                item.close()
            except Exception as exc:  # shutting down: log and keep closing the rest
                _log.warning("close failed", item=repr(item), error=repr(exc))
        self._closables = []
        if self.session is not None:
            self.session.close()
            self.session = None

    def stop(self) -> None:
        """Ask `run` to return (thread- and signal-safe)."""
        self._stop.set()

    # -- the loop ---------------------------------------------------------------------------------------

    def run(self) -> None:
        """Open the session, publish step 0, then serve until stopped; always closes the session."""
        try:
            self._open()
            self._start_serving()
            # One line on stdout that scripts and tests wait for (logs go to stderr).
            print(f"rvc-bt sim ready ns={self.keys.ns} seed={self.config.seed} "
                  f"realtime={self.config.realtime}", flush=True)
            _log.info("simulator up", seed=self.config.seed, realtime=self.config.realtime, ns=self.keys.ns,
                      listen=list(self.config.transport.listen), connect=list(self.config.transport.connect))
            if self.config.realtime:
                self._run_realtime()
            else:
                self._run_lockstep()
        finally:
            self.close()
            _log.info("simulator down")

    def _start_serving(self) -> None:
        """Publish step 0, then apply what arrived before it, in order (pipelining: and step ahead).

        The clock starts here (real time: stamps and ticks anchored now, after the renderer's warm-up)."""
        with self._lock:
            self.clock.start()
            self._publish(self.rig.initial(self.clock.now_s()))
            self._serving = True
            early, self._early = self._early, []
            for item in early:
                self._apply(item)
            if self._ahead is None:
                self._step_ahead()

    def _run_lockstep(self) -> None:
        """Steps happen in `_on_input`; here, only repeat the current frame and state while idle."""
        while True:
            with self._lock:
                wait = REPUBLISH_PERIOD_S - (time.monotonic() - self._last_publish_s)
                if wait <= 0.0:
                    self._republish()
                    wait = REPUBLISH_PERIOD_S
            if self._stop.wait(wait):
                return

    def _republish(self) -> None:
        """Idle: repeat the current frame and state for late joiners (same seqs). The state is rebuilt (same
        seq and stamp) so its counters show commands refused meanwhile: a sender that a lockstep robot refuses
        (another owns it) sees why nothing advances. Caller holds `_lock`."""
        if self._last_frame is not None:
            self._pub_frame.put(self._last_frame)
        assert self._last_state is not None
        if not self.config.realtime:
            self._last_state = self.rig.state(self._last_state.stamp_s)
        self._pub_state.put(self._last_state)
        self._last_publish_s = time.monotonic()

    def _run_realtime(self) -> None:
        clock = self.clock
        assert isinstance(clock, RealtimeClock)
        while not self._stop.is_set():
            clock.wait_next()
            with self._lock:
                now = clock.now_s()
                clock.advance()
                self._publish(self.rig.step(now, clock.now_s(), clock.frame_due()))


class _Undeclare:
    """Adapter: give a Zenoh queryable a `close()` like our publishers and subscribers."""

    def __init__(self, queryable: zenoh.Queryable) -> None:
        self._queryable = queryable

    def close(self) -> None:
        self._queryable.undeclare()


def _stop_when_orphaned(server: SimServer, period_s: float = 0.5) -> None:
    """Stop the server once this process's parent has gone (it is re-parented): an embedded simulator
    must not outlive an executive that was killed before it could stop it."""
    parent = os.getppid()

    def watch() -> None:
        while not server._stop.wait(period_s):
            if os.getppid() != parent:
                _log.warning("parent exited: stopping", parent_pid=parent)
                server.stop()
                return

    threading.Thread(target=watch, name="sim-parent-watch", daemon=True).start()


def serve_forever(config: SimConfig, exit_with_parent: bool = False) -> int:
    """Run the device until SIGINT/SIGTERM (or its parent's exit); returns the exit code (0 when clean)."""
    server = SimServer(config)
    if exit_with_parent:
        _stop_when_orphaned(server)

    def _on_signal(signum: int, _frame: object) -> None:
        server.stop()

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
