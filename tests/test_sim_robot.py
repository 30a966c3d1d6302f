"""The simulated robot (sim/robot.py): latency, limits, rejections, deadlines, e-stop; and eye motion."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from rvc_bt.errors import UsageError
from sim.motion import EyeMotion
from sim.robot import LimitCounters, SimRobot

DT = 1.0 / 60.0


@dataclass
class Cmd:
    seq: int
    deadline_s: float
    dq: tuple[float, ...]


@pytest.fixture
def robot() -> SimRobot:
    return SimRobot()


def z_cmd(seq: int, vz: float, deadline_s: float = 1e9) -> Cmd:
    return Cmd(seq, deadline_s, (0.0, 0.0, vz, 0.0, 0.0))


def test_home_matches_the_spec(robot: SimRobot) -> None:
    _, _, tip = robot.spec.home_points_m()
    needle = robot.needle()
    np.testing.assert_allclose(needle.tip_m, tip, atol=1e-9)
    assert needle.rcm_error_m < 1e-9
    assert robot.mode == "stopped"


def test_one_step_of_latency(robot: SimRobot) -> None:
    assert robot.submit(z_cmd(0, -1e-3))
    robot.step(0.0)
    assert np.all(robot.dq == 0.0)  # the command received this step drives the next one
    robot.step(DT)
    assert robot.dq[2] < 0.0 and robot.mode == "ok"


def test_acceleration_and_velocity_limits_clip_and_count(robot: SimRobot) -> None:
    v_max = robot.model.v_limit[2]
    a_max = robot.model.a_limit[2]
    for k in range(40):
        robot.submit(z_cmd(k, -10 * v_max))
        robot.step(k * DT)
        assert abs(robot.dq[2]) <= v_max + 1e-15
    assert robot.dq[2] == pytest.approx(-v_max)
    assert robot.limits.velocity == 39  # every step that integrated a command
    assert robot.limits.acceleration >= math.floor(v_max / (a_max * DT)) - 1
    # the first integrated step moved by at most a_max·dt² of velocity change
    fresh = SimRobot()
    fresh.submit(z_cmd(0, -v_max))
    fresh.step(0.0)
    fresh.step(DT)
    assert fresh.dq[2] == pytest.approx(-a_max * DT)


def _integrate_with_arrays(robot: SimRobot, dq_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray, LimitCounters]:
    """The limits as array operations (the robot's earlier form): the reference its float form must equal."""
    model, dt, limits = robot.model, robot.dt_s, LimitCounters()
    dq = np.minimum(np.maximum(dq_cmd, -model.v_limit), model.v_limit)
    limits.velocity = int(np.count_nonzero(dq != dq_cmd))
    max_change = model.a_limit * dt
    wanted = dq - robot.dq
    change = np.minimum(np.maximum(wanted, -max_change), max_change)
    limits.acceleration = int(np.count_nonzero(np.abs(wanted) > max_change * (1 + 1e-12)))
    dq = robot.dq + change
    q = robot.q + dq * dt
    q_clipped = np.minimum(np.maximum(q, model.q_lower), model.q_upper)
    limits.position = int(np.count_nonzero(q_clipped != q))
    return q_clipped, np.where(q_clipped != q, 0.0, dq), limits


def test_integration_equals_the_array_form_bit_for_bit() -> None:
    """Random states and commands that hit every limit (and land exactly on some): same bits, same counts."""
    rng = np.random.default_rng(7)
    robot = SimRobot()
    model = robot.model
    hit = LimitCounters()
    for trial in range(300):
        span = model.q_upper - model.q_lower
        robot.q = model.q_lower + span * rng.uniform(-0.01, 1.01, robot.nq)
        robot.q = np.minimum(np.maximum(robot.q, model.q_lower), model.q_upper)
        robot.dq = model.v_limit * rng.uniform(-1.0, 1.0, robot.nq)
        dq_cmd = model.v_limit * rng.uniform(-1.5, 1.5, robot.nq)
        if trial % 3 == 0:  # ties: a command exactly at the limit, or exactly the current velocity
            dq_cmd[trial % robot.nq] = model.v_limit[trial % robot.nq]
            dq_cmd[(trial + 1) % robot.nq] = robot.dq[(trial + 1) % robot.nq]
        if trial % 5 == 0:
            dq_cmd[trial % robot.nq] = -0.0
        want_q, want_dq, want_limits = _integrate_with_arrays(robot, dq_cmd)
        robot.limits = LimitCounters()
        robot._integrate(dq_cmd)
        assert robot.q.tobytes() == want_q.tobytes() and robot.dq.tobytes() == want_dq.tobytes()
        assert robot.limits == want_limits
        hit.position += want_limits.position
        hit.velocity += want_limits.velocity
        hit.acceleration += want_limits.acceleration
    assert hit.position > 0 and hit.velocity > 0 and hit.acceleration > 0  # every limit was exercised


def test_position_limit_clips_and_zeroes_velocity(robot: SimRobot) -> None:
    lower = robot.model.q_lower[2]
    robot.q[2] = lower + 1e-6
    robot.dq[2] = -1e-3
    robot.submit(z_cmd(0, -1e-3))
    robot.step(0.0)
    robot.submit(z_cmd(1, -1e-3))
    robot.step(DT)
    assert robot.q[2] == lower and robot.dq[2] == 0.0
    assert robot.limits.position >= 1


@pytest.mark.parametrize("command", [
    Cmd(0, 1.0, (0.0, 0.0, math.nan, 0.0, 0.0)),
    Cmd(0, 1.0, (0.0, 0.0, math.inf, 0.0, 0.0)),
    Cmd(0, 1.0, (0.0, 0.0, 0.0)),
    Cmd(0, math.nan, (0.0,) * 5),
], ids=["nan", "inf", "wrong-length", "nan-deadline"])
def test_malformed_commands_are_rejected_and_counted(robot: SimRobot, command: Cmd) -> None:
    assert not robot.submit(command)
    assert robot.rejected_commands == 1
    robot.step(0.0)
    robot.step(DT)
    assert np.all(robot.dq == 0.0) and robot.mode == "stopped"


def test_out_of_order_seq_is_rejected(robot: SimRobot) -> None:
    assert robot.submit(z_cmd(5, -1e-3))
    assert not robot.submit(z_cmd(5, -1e-3))
    assert not robot.submit(z_cmd(3, -1e-3))
    assert robot.submit(z_cmd(6, -1e-3))
    assert robot.rejected_commands == 2 and robot.last_command_seq == 6


def test_missed_deadline_brakes_to_zero(robot: SimRobot) -> None:
    for k in range(10):
        robot.submit(z_cmd(k, -1e-3, deadline_s=(k + 3) * DT))
        robot.step(k * DT)
    assert robot.dq[2] < 0.0
    robot.step(10 * DT)  # no new command: the active one (seq 9, deadline 12·dt) still holds
    assert robot.dq[2] < 0.0
    robot.step(11 * DT)  # still before seq 9's deadline: it keeps driving
    assert robot.dq[2] < 0.0 and robot.mode == "ok"
    robot.step(12 * DT)  # its deadline: brake, and nothing is left to drive the robot
    assert np.all(robot.dq == 0.0) and robot.mode == "stopped"
    robot.step(13 * DT)
    assert np.all(robot.dq == 0.0) and robot.mode == "stopped"


def test_expired_command_stops_within_one_step(robot: SimRobot) -> None:
    for k in range(10):
        robot.submit(z_cmd(k, -1e-3, deadline_s=(k + 3) * DT))
        robot.step(k * DT)
    robot.submit(z_cmd(10, -1e-3, deadline_s=10 * DT))  # already expired when it becomes active
    robot.step(10 * DT)  # seq 9 still valid
    assert robot.dq[2] < 0.0
    robot.step(11 * DT)  # seq 10 active but expired: brake
    assert np.all(robot.dq == 0.0) and robot.mode == "stopped"
    q_stopped = robot.q.copy()
    robot.step(12 * DT)
    np.testing.assert_array_equal(robot.q, q_stopped)


def test_a_command_drives_every_step_until_its_deadline_without_a_newer_one(robot: SimRobot) -> None:
    """Real time: an executive one period late must not make the robot stop and start (robot contract
    item 3: an accepted command drives the joints until its deadline_s)."""
    assert robot.submit(z_cmd(0, -1e-3, deadline_s=10.5 * DT))
    robot.step(0.0)  # one step of latency
    velocities = []
    for k in range(1, 14):
        robot.step(k * DT)
        velocities.append(robot.dq[2])
    assert all(v < 0.0 for v in velocities[:10]), velocities  # steps 1..10 start before the deadline
    assert all(v == 0.0 for v in velocities[10:]), velocities  # from step 11 (past 10.5·dt): stopped
    assert robot.mode == "stopped"


def test_a_newer_command_replaces_the_kept_one(robot: SimRobot) -> None:
    robot.submit(z_cmd(0, -1e-3))
    robot.step(0.0)
    robot.step(DT)
    robot.step(2 * DT)  # command 0 still drives
    assert robot.dq[2] < 0.0
    robot.submit(z_cmd(1, 0.0))
    robot.step(3 * DT)  # latency: command 0 still drives this step
    assert robot.dq[2] < 0.0
    for k in range(4, 40):
        robot.step(k * DT)  # command 1 (zero velocity) now drives, decelerating to rest
    assert robot.dq[2] == 0.0 and robot.mode == "ok"


def test_a_rejected_command_leaves_the_active_one_driving(robot: SimRobot) -> None:
    """Robot contract item 2: a refused command does not change the motion."""
    robot.submit(z_cmd(0, -1e-3))
    robot.step(0.0)
    robot.step(DT)
    assert not robot.submit(Cmd(1, 1e9, (math.nan,) * 5))
    robot.step(2 * DT)
    robot.step(3 * DT)
    assert robot.dq[2] < 0.0 and robot.mode == "ok" and robot.rejected_commands == 1


def test_estop_reset_reports_stopped_until_a_new_command_acts(robot: SimRobot) -> None:
    """docs/sim.md: after EStop(engaged=False) the mode is `stopped` until a new valid command (`ok`)."""
    for k in range(3):
        robot.submit(z_cmd(k, -1e-3))
        robot.step(k * DT)
    assert robot.mode == "ok"
    robot.set_estop(True)
    assert robot.mode == "estopped"
    robot.set_estop(False)
    assert robot.mode == "stopped"
    robot.step(3 * DT)
    assert robot.mode == "stopped" and np.all(robot.dq == 0.0)


def test_estop_latches_until_released(robot: SimRobot) -> None:
    for k in range(5):
        robot.submit(z_cmd(k, -1e-3))
        robot.step(k * DT)
    robot.set_estop(True)
    assert robot.mode == "estopped" and np.all(robot.dq == 0.0)
    q = robot.q.copy()
    for k in range(5, 10):
        assert not robot.submit(z_cmd(k, -1e-3))
        robot.step(k * DT)
        assert np.all(robot.dq == 0.0) and robot.mode == "estopped"
    np.testing.assert_array_equal(robot.q, q)
    robot.set_estop(False)
    assert robot.mode == "stopped"
    robot.submit(z_cmd(10, -1e-3))
    robot.step(10 * DT)
    robot.step(11 * DT)
    assert robot.mode == "ok" and robot.dq[2] < 0.0


def test_eye_motion_is_smooth_mostly_z_and_zero_at_start() -> None:
    motion = EyeMotion(amplitude_m=50e-6, frequency_hz=0.5)
    np.testing.assert_allclose(motion.offset_m(0.0), 0.0, atol=1e-18)
    ts = np.linspace(0.0, 4.0, 801)
    offsets = np.array([motion.offset_m(t) for t in ts])
    span = offsets.max(axis=0) - offsets.min(axis=0)
    assert span[2] == pytest.approx(100e-6, rel=1e-3)
    assert 0 < span[0] < 0.5 * span[2] and 0 < span[1] < 0.5 * span[2]
    numeric = np.gradient(offsets[:, 2], ts)
    analytic = np.array([motion.velocity_m_s(t)[2] for t in ts])
    np.testing.assert_allclose(numeric[1:-1], analytic[1:-1], atol=2e-6)
    assert not EyeMotion().enabled and np.all(EyeMotion().offset_m(1.0) == 0.0)
    with pytest.raises(UsageError, match="amplitude"):
        EyeMotion(amplitude_m=-1.0, frequency_hz=1.0)


@dataclass
class SentCmd:
    seq: int
    deadline_s: float
    dq: tuple[float, ...]
    sender: str


def s_cmd(sender: str, seq: int, vz: float) -> SentCmd:
    return SentCmd(seq, 1e9, (0.0, 0.0, vz, 0.0, 0.0), sender)


def test_first_sender_owns_the_robot_and_others_are_rejected_and_counted(robot: SimRobot) -> None:
    assert robot.submit(s_cmd("executive", 0, -1e-3))
    robot.step(0.0)
    assert robot.owner == "executive"
    for k in range(1, 6):
        assert not robot.submit(s_cmd("intruder", 100 + k, +1e-3))  # higher seq does not help
        assert robot.submit(s_cmd("executive", k, -1e-3))
        robot.step(k * DT)
    assert robot.foreign_commands == 5 and robot.rejected_commands == 5
    assert robot.is_foreign(s_cmd("intruder", 99, 0.0)) and not robot.is_foreign(s_cmd("executive", 99, 0.0))
    assert robot.dq[2] < 0.0  # only the owner's downward command ever acted
    assert robot.last_command_seq == 5


def test_foreign_command_alone_cannot_move_an_owned_robot(robot: SimRobot) -> None:
    robot.submit(s_cmd("executive", 0, 0.0))
    robot.step(0.0)
    q = robot.q.copy()
    for k in range(1, 10):  # the owner is silent, but for less than owner_timeout_s (0.5 s)
        assert not robot.submit(s_cmd("intruder", k, +1e-3))
        robot.step(k * DT)
    np.testing.assert_array_equal(robot.q, q)
    assert robot.foreign_commands == 9
    assert robot.mode == "ok"  # the owner's still command (deadline far ahead) keeps holding the robot


def test_ownership_lapses_after_the_owner_is_silent_past_the_timeout() -> None:
    robot = SimRobot(owner_timeout_s=0.1)
    robot.submit(s_cmd("executive", 10, 0.0))
    robot.step(0.0)
    robot.step(0.05)
    assert not robot.submit(s_cmd("other", 0, 0.0))
    robot.step(0.2)  # 0.2 s after the owner's last command
    assert robot.submit(s_cmd("other", 0, -1e-3))  # a new owner starts its own seq order
    assert robot.owner == "other"
    assert not robot.submit(s_cmd("executive", 11, 0.0))  # the old owner is now the foreign one


class FakeMonotonic:
    """A wall clock (monotonic seconds) the test moves by hand."""

    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def test_ownership_lapses_after_the_owner_is_silent_past_the_timeout_of_wall_time() -> None:
    """Lockstep: the device clock stands still while the owner does not step it, so a quiet owner must
    lose the robot by wall-clock time too (else `rvc-bt run --connect` is locked out for good)."""
    wall = FakeMonotonic()
    robot = SimRobot(monotonic_s=wall)
    robot.submit(s_cmd("calibrate", 0, 0.0))
    robot.step(0.0)
    robot.submit(s_cmd("calibrate", 1, 0.0))
    robot.step(DT)  # the device clock now stays at 1/60 s: nobody steps it
    wall.now_s += 0.4
    assert not robot.submit(s_cmd("executive", 0, 0.0)) and robot.foreign_commands == 1
    wall.now_s += 0.2  # 0.6 s of wall time since the owner's last command
    assert not robot.owner_active()
    assert robot.submit(s_cmd("executive", 0, 0.0)) and robot.owner == "executive"
    assert not robot.submit(s_cmd("calibrate", 2, 0.0))  # the old owner is now the foreign one


def test_estop_reset_releases_ownership(robot: SimRobot) -> None:
    robot.submit(s_cmd("executive", 0, 0.0))
    robot.step(0.0)
    robot.set_estop(True)
    robot.set_estop(False)
    assert robot.owner is None
    assert robot.submit(s_cmd("console", 0, 0.0)) and robot.owner == "console"
    robot.release_ownership()
    assert robot.owner is None and not robot.owner_active()
    with pytest.raises(ValueError, match="owner_timeout_s"):
        SimRobot(owner_timeout_s=0.0)


@pytest.mark.parametrize("dt_s", [0.0, -DT, math.inf, math.nan])
def test_a_control_period_that_is_not_positive_is_refused(dt_s: float) -> None:
    with pytest.raises(ValueError, match="dt_s must be a finite positive number"):
        SimRobot(dt_s=dt_s)


def robot_view(robot: SimRobot) -> tuple[object, ...]:
    """Everything of the robot that a state, a later step or a later submit can see."""
    return (robot.q.tobytes(), robot.dq.tobytes(), robot.mode, robot.last_command_seq, robot.rejected_commands,
            robot.foreign_commands, robot.owner, robot.owner_active(), robot.clock_s, robot.limits)


def test_submit_late_after_the_step_equals_submit_before_it() -> None:
    """The lockstep server's pipelining: stepping first and then `submit_late` gives the serial robot."""
    script: list[SentCmd | None] = [s_cmd("executive", k, -1e-3 * (k % 3)) for k in range(8)]
    script += [None] * 8  # the owner falls silent past the timeout
    script += [s_cmd("other", 0, -2e-3), s_cmd("executive", 9, 0.0), s_cmd("other", 0, 0.0)]  # takeover, stale
    script += [SentCmd(1, 3.5 * DT, (0.0, 0.0, -1e-3, 0.0, 0.0), "other"),  # expires before it acts
               SentCmd(2, 1e9, (math.nan,) * 5, "other"), s_cmd("other", 3, -1e-3), "estop",
               s_cmd("other", 4, -1e-3), "release", s_cmd("console", 0, 1e-3), s_cmd("console", 1, 1e-3)]
    serial, piped = SimRobot(owner_timeout_s=0.1), SimRobot(owner_timeout_s=0.1)
    for k, command in enumerate(script):
        if isinstance(command, str):  # e-stop events come between steps, to both alike
            serial.set_estop(command == "estop")
            piped.set_estop(command == "estop")
            continue
        submitted_s = piped.clock_s
        accepted = serial.submit(command) if command is not None else None
        serial.step(k * DT)
        piped.step(k * DT)
        if command is not None:
            assert piped.submit_late(command, submitted_s) == accepted, f"step {k}"
        assert robot_view(piped) == robot_view(serial), f"after step {k}"
    assert serial.foreign_commands == 1 and serial.owner == "console" and serial.limits.acceleration > 0


def test_submit_late_refuses_a_queued_command(robot: SimRobot) -> None:
    robot.submit(z_cmd(0, -1e-3))
    robot.step(0.0)  # command 0 is now the active one
    robot.submit(z_cmd(1, -1e-3))  # and command 1 is queued for the next step
    with pytest.raises(RuntimeError, match="already queued"):
        robot.submit_late(z_cmd(2, -1e-3), 0.0)


def test_a_clone_steps_without_touching_the_original(robot: SimRobot) -> None:
    """SimRig.clone (pipelining): limit counters and per-sender rejections a copy's steps add in place
    stay in the copy."""
    assert robot.submit(s_cmd("executive", 0, 0.0))
    robot.step(0.0)
    before = robot_view(robot)
    twin = robot.clone()
    assert twin.submit(s_cmd("executive", 1, -1.0))  # far past the velocity limit: clipped and counted
    twin.step(1 / 60)
    twin.step(2 / 60)  # one step of device latency: it acts now
    assert not twin.submit(s_cmd("intruder", 2, 0.0))
    assert twin.limits.velocity > 0 and twin._foreign_by_sender == {"intruder": 1}
    assert robot_view(robot) == before
    assert robot.limits == LimitCounters() and robot._foreign_by_sender == {}
