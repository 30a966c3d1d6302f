"""One trial, end to end: devices (embedded simulator or networked), models, detectors, tree, loop, summary.

`run_trial` is what `rvc-bt run` calls; everything that can be checked before motion (tree, goal,
calibration, weights, devices) is checked before the first command.
"""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rvc_bt.control.mpc import MpcSettings, RcmMpc
from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.executive import interrupt
from rvc_bt.executive.context import Context
from rvc_bt.executive.device_link import DeviceLink
from rvc_bt.executive.goal_picker import on_a_vein, pick_goal
from rvc_bt.executive.heap import fix_mmap_threshold
from rvc_bt.executive.mpc_prepare import PrepareMpc
from rvc_bt.executive.perception_pipeline import PerceptionPipeline
from rvc_bt.executive.robot_link import RobotLink, executive_sender
from rvc_bt.executive.runner import Executive, RunOutcome
from rvc_bt.executive.snapshot import SnapshotStream
from rvc_bt.log import bind_trial, get_logger
from rvc_bt.model.robot_model import RobotModel
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.contact_ncc import NccContactDetector
from rvc_bt.perception.tip_tracker import TipTracker
from rvc_bt.plugins.base import Plugin
from rvc_bt.transport.session import TransportConfig
from rvc_bt.tree.load import NO_ABORT_NOTE, LoadedTree

_log = get_logger("trial")


def _tree_goals(tree: LoadedTree) -> list[tuple[str, tuple[float, float]]]:
    """(node name, goal_px) of every WaitForGoal in the tree that sets its goal in its parameters."""
    from rvc_bt.skills.wait_for_goal import WaitForGoal

    out = []
    for node in tree.root.iterate():
        if isinstance(node, WaitForGoal) and node.params.goal_px is not None:
            out.append((node.name, (float(node.params.goal_px[0]), float(node.params.goal_px[1]))))
    return out


def _holds_past_budget(tree: LoadedTree, max_duration_s: float) -> list[tuple[str, float]]:
    """(node name, duration) of every Hold in the main tree that alone lasts longer than the time budget."""
    from rvc_bt.skills.hold import Hold

    return [(node.name, float(node.params.duration_s)) for node in tree.root.iterate()
            if isinstance(node, Hold) and node.params.duration_s >= max_duration_s]


def _goal_margin_px(tree: LoadedTree) -> float:
    """The border margin the tree's WaitForGoal nodes refuse goals within (the widest; 0 with none)."""
    from rvc_bt.skills.wait_for_goal import WaitForGoal

    return max((float(n.params.margin_px) for n in tree.root.iterate() if isinstance(n, WaitForGoal)), default=0.0)


def _check_goal(image: Any, width: int, height: int, goal: tuple[float, float], require_vein: bool,
                what: str, fix: str, margin_px: float = 0.0) -> None:
    """UsageError (before anything moves) for a goal off the image, within `margin_px` of its border (the
    skill that takes the goal would fail the trial on it later), or, unless allowed, off the veins."""
    u, v = goal
    if not (margin_px <= u <= width - 1 - margin_px and margin_px <= v <= height - 1 - margin_px):
        near = f" (or within {margin_px:g} px of its border, WaitForGoal's margin_px)" if margin_px > 0 else ""
        raise UsageError(f"{what}: off the {width}x{height} image{near}")
    if require_vein and not on_a_vein(image, goal):
        raise UsageError(f"{what}: not on a vein in the first frame (no vessel within 4 px); {fix}, or pass "
                         "--allow-off-vein for a deliberate target")


@dataclass
class TrialOptions:
    """What `rvc-bt run` was asked to do."""

    tree: LoadedTree
    seed: int = 0
    goal_px: tuple[float, float] | None = None
    goal_from_console: bool = False  # wait for a click in the console instead of choosing a goal
    require_vein: bool = True  # refuse a goal (--goal, the tree's, a click) that is not on a vein
    realtime: bool = False
    transport: TransportConfig | None = None  # None: start the embedded simulator
    listen: tuple[str, ...] = ()  # embedded mode: where viewers (watch, console) can connect
    ns: str = "rvc"
    calibration_file: Path | None = None
    weights_file: Path | None = None
    max_duration_s: float = 60.0
    motion: str | None = None
    latency_steps: int = 1  # the simulated robot applies a command one control step after it arrives
    sim_args: list[str] = field(default_factory=list)
    # Called once the devices and context exist (e.g. a RecordingAttachment or a LatencyProbe); returns an
    # on_tick hook (tick, state, command, entries) or None.
    attach: Callable[[DeviceLink, Context, str], Callable[..., None] | None] | None = None
    # A simulator and session kept across trials (rvc_bt.devices.shared_sim.SharedSimulator); reset per trial.
    shared: Any = None


@dataclass
class TrialResult:
    outcome: RunOutcome
    shared: dict[str, Any]
    metrics: dict[str, Any]
    trial_id: str


def tree_needs(tree: LoadedTree, what: str) -> bool:
    """Whether any node of the tree (or its abort policy) requires the context service `what`."""
    return any(isinstance(node, Plugin) and what in node.requires for node in tree.nodes.values())


def parse_goal(text: str | None) -> tuple[float, float] | None:
    """`X,Y` in pixels → (x, y); None for no goal or `console`; UsageError naming the flag otherwise."""
    if text is None or text == "console":
        return None
    try:
        u, v = (float(part) for part in text.split(","))
    except ValueError:
        raise UsageError(f"--goal {text!r}: expected X,Y in pixels, e.g. --goal 400,250") from None
    if not (np.isfinite(u) and np.isfinite(v)):
        raise UsageError(f"--goal {text!r}: coordinates must be finite")
    return u, v


def run_trial(options: TrialOptions) -> TrialResult:
    """Run one trial (blocks until the tree ends); the embedded simulator is stopped in every case."""
    from rvc_bt.devices.embedded_sim import free_loopback_endpoint, start_simulator, stop_simulator

    fix_mmap_threshold()  # frames freed go back to the OS: flat memory over many trials (heap.py)
    trial_id = bind_trial()
    if options.tree.abort is None:
        _log.warning("no_abort_policy", tree=options.tree.name, note=NO_ABORT_NOTE)
    for name, hold_s in _holds_past_budget(options.tree, options.max_duration_s):
        _log.warning("hold_exceeds_budget", node=name, duration_s=hold_s, max_duration_s=options.max_duration_s,
                     note=f"node {name!r} holds {hold_s:g} s, longer than the trial's time budget of "
                          f"{options.max_duration_s:g} s: the budget ends the trial during it (raise --max-duration)")
    sim_proc: subprocess.Popen[str] | None = None
    transport = options.transport
    embedded = transport is None
    link: DeviceLink | None = None
    truth = None
    owns_link = options.shared is None
    try:
        if options.shared is not None:
            options.shared.reset(options.seed)
            link = options.shared.link
            embedded = True
        elif embedded:
            endpoint = free_loopback_endpoint()
            args = ["--seed", str(options.seed), "--listen", endpoint, "--ns", options.ns, *options.sim_args]
            if options.realtime:
                args.append("--realtime")
            if options.motion:
                args += ["--motion", options.motion]
            sim_proc = start_simulator(args)
            transport = TransportConfig(connect=(endpoint,), listen=options.listen, ns=options.ns)
        if link is None:
            assert transport is not None
            link = DeviceLink(transport)
        if embedded:
            from rvc_bt.evaluation.run_summary import TruthMonitor

            truth = TruthMonitor(link.session, link.keys)
        info = link.fetch_info()
        model = RobotModel(info.description)
        camera = info.camera
        if options.calibration_file is not None:
            calibration = CameraRobotCalibration.load(options.calibration_file, camera.width, camera.height,
                                                      camera.px_per_mm)
        else:
            calibration = CameraRobotCalibration.prior(camera.width, camera.height, camera.px_per_mm)
        puncture_detector = None
        if tree_needs(options.tree, "puncture_detector"):
            from rvc_bt.puncture.detector import PunctureDetector

            puncture_detector = PunctureDetector(options.weights_file)
        robot = RobotLink(link.commands, model.nq, lockstep=not options.realtime, sender=executive_sender())
        mpc = RcmMpc(model, MpcSettings(latency_steps=options.latency_steps))
        context = Context(robot=robot, model=model, mpc=mpc, camera=camera, calibration=calibration,
                          tracker=TipTracker(), contact_detector=NccContactDetector(),
                          puncture_detector=puncture_detector, goal_px=options.goal_px,
                          latest_goal=link.goals.latest, require_vein=options.require_vein)
        for top in (options.tree.root, options.tree.abort):
            for node in top.iterate() if top is not None else ():
                node.setup(context=context)
        pipeline = PerceptionPipeline(context)
        first = link.wait_state(-1, 20.0)
        # The newest frame, also when it is from the step before (a device idling at an odd lockstep step has
        # no frame at the state's own stamp, and none comes until a command steps it).
        frame = link.wait_frame(first.stamp_s - 1.0 / camera.frame_rate_hz - 1e-6, 20.0)
        if frame is None:
            raise DeviceError(f"camera: no frame on {link.keys.frame!r} within 20 s of robot state seq "
                              f"{first.seq} (is the camera publishing?)")
        pipeline(frame, first)
        tree_goals = _tree_goals(options.tree)
        if context.goal_px is not None and tree_goals:
            raise UsageError(f"--goal: node {tree_goals[0][0]!r} of the tree sets goal_px, which would win; drop "
                             f"one (or `--set {tree_goals[0][0]}.goal_px=[U,V]`)")
        margin_px = _goal_margin_px(options.tree)
        for name, goal in tree_goals:
            _check_goal(frame.image, camera.width, camera.height, goal, options.require_vein,
                        f"node {name!r}: goal_px {goal[0]:g},{goal[1]:g}", "set goal_px on a vein", margin_px)
        if context.goal_px is not None:
            u, v = context.goal_px
            _check_goal(frame.image, camera.width, camera.height, context.goal_px, options.require_vein,
                        f"--goal {u:g},{v:g}", "click on a vein", margin_px)
        elif tree_goals:
            _log.info("goal_chosen", goal_px=[round(c, 1) for c in tree_goals[0][1]], source="tree",
                      node=tree_goals[0][0])
        elif embedded and not options.goal_from_console:
            tip = context.perception.tip
            if tip is not None and tip.uv_px is not None:
                tip_uv = tip.uv_px
            else:  # defocused at the start height: where the kinematics and the calibration put the tip
                uv = calibration.project(model.kinematics(np.asarray(first.q, dtype=float)).tip_m)
                tip_uv = (float(uv[0]), float(uv[1]))
                _log.warning("tip_not_visible_at_start", using="kinematic prior", tip_px=[round(c, 1) for c in tip_uv])
            trocar_uv = calibration.project(model.trocar_m[:2])
            context.goal_px = pick_goal(frame.image, tip_uv,
                                        approach_from_uv_px=(float(trocar_uv[0]), float(trocar_uv[1])))
            context.goal_picked = True
            _log.info("goal_chosen", goal_px=[round(c, 1) for c in context.goal_px], source="vein picker")
        if context.goal_px is None:  # a connected device, or --goal console: say what the tree waits for
            _log.warning("waiting_for_goal", hint="click a vein in a console attached to this trial (`rvc-bt run "
                         "... --console PORT`, or `rvc-bt console --connect EP` to the device's or this run's "
                         "--listen endpoint), or run again with --goal U,V", key=link.keys.ui_goal)
        on_tick = options.attach(link, context, trial_id) if options.attach is not None else None
        snapshots = SnapshotStream(options.tree.root, link.publish_snapshot, trial_id, options.tree.name)
        executive = Executive(options.tree.root, link, robot, pipeline, snapshots, context.entries,
                              frame_rate_hz=camera.frame_rate_hz, lockstep=not options.realtime,
                              abort_root=options.tree.abort, on_tick=on_tick, on_state=PrepareMpc(mpc, robot))
        outcome = executive.run(options.max_duration_s)
        interrupt.record_only()  # the trial has ended: a signal now must not cost its summary or recording
        metrics: dict[str, Any] = {}
        if truth is not None:
            from rvc_bt.evaluation.run_summary import summarize_run

            if robot.state is not None:
                link.states.wait_for(lambda s: s.seq >= robot.state.seq, 0.5)  # type: ignore[union-attr]
            metrics = summarize_run(truth, context.shared, camera.px_per_mm)
        return TrialResult(outcome, dict(context.shared), metrics, trial_id)
    finally:
        if truth is not None:
            truth.close()
        if link is not None and owns_link:
            with contextlib.suppress(Exception):
                link.close()
        if sim_proc is not None:
            stop_simulator(sim_proc)
