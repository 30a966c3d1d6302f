"""Receding-horizon QP over joint velocities with the RCM as a hard linearized constraint (ProxSuite).

Each tick linearizes the tip and the RCM error at the measured configuration, builds one dense QP over
the next `horizon` joint velocities, solves it warm-started from the previous tick, and returns the first
velocity. Infeasible, unconverged or invalid requests give zero velocity and a status, never NaN.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field

import numpy as np
import proxsuite
from numpy.typing import NDArray

from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.errors import ControlError
from rvc_bt.log import get_logger
from rvc_bt.model.robot_model import Kinematics, RobotModel

Array = NDArray[np.float64]
_log = get_logger("mpc")

# Tip-speed polytope in a frame whose first axis points at the target: |v·e1| <= 0.9 v, |v·e2|, |v·e3|
# <= 0.3 v keeps ||v|| <= 0.995 v while letting straight moves use 90 % of the limit.
_SPEED_FRACTIONS = np.array([0.9, 0.3, 0.3])


def _kron(left: Array, right: Array) -> Array:
    """np.kron for 2-D arrays by one broadcast (np.kron's generic path costs ~50 µs per call here)."""
    a, b = left.shape
    r, c = right.shape
    return (left[:, None, :, None] * right[None, :, None, :]).reshape(a * r, b * c)


def _cross(u: Array, v: Array) -> Array:
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


class MpcStatus(enum.Enum):
    """Outcome of one solve; anything but SOLVED means the command is zero velocity."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    NOT_CONVERGED = "not_converged"
    INVALID_INPUT = "invalid_input"


@dataclass(frozen=True)
class MpcSettings:
    """Horizon, weights and limits of the controller (SI units)."""

    horizon: int = 10
    blocks: tuple[int, ...] | None = None  # move blocking: steps per decision block; None = default_blocks
    dt_s: float = 1.0 / 60.0
    latency_steps: int = 0  # device command latency: the command takes effect this many steps later
    rcm_tolerance_m: float = 10e-6
    rcm_margin: float = 0.3
    rcm_recovery_m_per_step: float = 2e-6
    path_tolerance_m: float = 0.3e-6
    tip_speed_limit_m_s: float = 1e-3
    workspace_min_m: tuple[float, float, float] = (-4e-3, -4e-3, -0.5e-3)
    workspace_max_m: tuple[float, float, float] = (4e-3, 4e-3, 6e-3)
    rcm_weight: float = 0.01  # per µm²: keeps the RCM centred so its hard rows rarely bind
    path_weight: float = 0.01  # per µm² of deviation from a plane/line
    tracking_weight: float = 1.0
    terminal_weight: float = 5.0
    smoothness_weight: float = 1e-2
    effort_weight: float = 1e-4
    max_iter: int = 1000
    eps_abs: float = 1e-2  # rows are in µm or fractions of a limit: 10 nm, 1 % (measured: p99 solve 0.6 → 0.2 ms)

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ControlError(f"MpcSettings.horizon must be >= 1, got {self.horizon}")
        for name in ("dt_s", "rcm_tolerance_m", "tip_speed_limit_m_s", "path_tolerance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ControlError(f"MpcSettings.{name} must be positive and finite, got {value}")
        if self.blocks is not None and (sum(self.blocks) != self.horizon or min(self.blocks) < 1):
            raise ControlError(f"MpcSettings.blocks {self.blocks} must be positive and sum to horizon {self.horizon}")
        if not 0 < self.rcm_margin <= 1:
            raise ControlError(f"MpcSettings.rcm_margin must be in (0, 1], got {self.rcm_margin}")


def default_blocks(horizon: int) -> tuple[int, ...]:
    """Move blocking: two single steps, then the rest of the horizon in three growing blocks."""
    if horizon <= 3:
        return (1,) * horizon
    rest = horizon - 2
    sizes = [rest // 3 + (1 if i < rest % 3 else 0) for i in range(3)]
    return (1, 1, *sorted(s for s in sizes if s > 0))


@dataclass(frozen=True)
class MotionRequest:
    """What a skill asks of one tick: a tip reference, a path constraint, and optional limit overrides."""

    target_m: Array  # (3,) point, or (horizon, 3) trajectory
    path: PathConstraint = field(default_factory=PathConstraint.free)
    tip_speed_limit_m_s: float | None = None
    floor_z_m: float | None = None


@dataclass(frozen=True)
class MpcResult:
    """The command to send and what the solver said about it."""

    dq: Array
    status: MpcStatus
    solve_time_us: float
    iterations: int
    rcm_error_m: float
    predicted_tip_m: Array
    message: str = ""
    qp_time_us: float = 0.0  # ProxSuite's own setup + solve time (0 when no QP ran)

    @property
    def ok(self) -> bool:
        return self.status is MpcStatus.SOLVED


@dataclass(frozen=True)
class _Linearization:
    """Everything of one QP that depends on the measured state and the speed limit, not on the target:
    kinematics, Jacobian rows, the Hessian before path terms, and the state's bounds (`RcmMpc.prepare`)."""

    key: bytes  # q, previous command and speed limit, exactly
    kin: Kinematics
    rcm_now: float
    step_um: float
    per_step: Array
    tip_steps: Array
    tip_ends: Array
    weighted: Array
    hessian: Array  # read-only: a request with a path adds to a copy
    smooth_gradient: Array
    rcm_gradient: Array
    rcm_rows: Array
    rcm_lower: Array
    rcm_upper: Array
    end_steps: Array
    accel_lo: Array
    accel_hi: Array
    q_lo: Array
    q_hi: Array


class RcmMpc:
    """The controller: one dense ProxSuite QP object reused (warm-started) across ticks.

    Decision variables are joint velocities held over move-blocking blocks (divided by their limits, so
    dimensionless); the prediction runs over every step of the horizon. Within a block the linearized
    motion is a straight line, so position-type constraints (RCM, joint limits, workspace, path) are exact
    when imposed at block ends, and rate-type ones (acceleration, tip speed) once per block.
    """

    def __init__(self, robot: RobotModel, settings: MpcSettings | None = None) -> None:
        self.robot = robot
        self.settings = settings or MpcSettings()
        s = self.settings
        n, horizon = robot.nq, s.horizon
        self.blocks = s.blocks or default_blocks(horizon)
        n_blocks = len(self.blocks)
        self.n_joints = n
        self.n_var = n * n_blocks
        # Step-from-block map (horizon x blocks) and the steps at which each block ends.
        step_of = np.repeat(np.arange(n_blocks), self.blocks)
        self._block_map = np.eye(n_blocks)[step_of]
        self._block_ends = np.cumsum(self.blocks) - 1
        # lower[k, b] = number of steps of block b done by the end of step k.
        lower = np.tril(np.ones((horizon, horizon))) @ self._block_map
        self._lower_steps = lower  # (horizon x blocks)
        self._lower_ends = lower[self._block_ends]  # (blocks x blocks)
        diff = np.eye(n_blocks) - np.eye(n_blocks, k=-1)
        self._difference = np.kron(diff, np.eye(n))
        sizes = {"rcm": 2, "joint": n, "accel": n, "speed": 3, "workspace": 3, "path": 2}
        self._row_slices: dict[str, slice] = {}
        start = 0
        for name, size in sizes.items():
            self._row_slices[name] = slice(start, start + size * n_blocks)
            start += size * n_blocks
        self.n_in = start
        self._c_mat = np.zeros((self.n_in, self.n_var))
        # Constant blocks: joint displacement at block ends in "steps at full speed", block-to-block change.
        self._c_mat[self._row_slices["joint"]] = np.kron(self._lower_ends, np.eye(n))
        self._c_mat[self._row_slices["accel"]] = self._difference
        self._lower_b = np.zeros(self.n_in)
        self._upper_b = np.zeros(self.n_in)
        self._v_box = np.ones(self.n_var)
        # Smoothness between blocks is weighted by how many steps apart their centres are.
        self._regularizer = (2.0 * s.smoothness_weight * self._difference.T @ self._difference
                             + 2.0 * s.effort_weight * np.kron(np.diag(self.blocks), np.eye(n)))
        self._block_eye = np.eye(n_blocks)
        gaps = np.r_[1.0, 0.5 * (np.array(self.blocks[:-1]) + np.array(self.blocks[1:]))]
        self._accel = (gaps[:, None] * (robot.a_limit * s.dt_s / robot.v_limit)[None, :]).reshape(-1)
        weights = np.full(horizon, s.tracking_weight)
        weights[-1] += s.terminal_weight
        self._weight_rows = np.repeat(weights, 3)
        self._qp: proxsuite.proxqp.dense.QP | None = None
        self._last_dq = np.zeros(n)
        self._lin: _Linearization | None = None
        self._last_speed = self.settings.tip_speed_limit_m_s  # what `prepare` assumes the next request asks
        self.solves = 0  # calls of `solve`
        self.prepared_hits = 0  # solves that found their linearization already built by `prepare`
        self.cold_restarts = 0  # solves a warm start failed and a cold start re-solved (for benches and logs)

    def reset(self) -> None:
        """Forget the warm start and the previous command (e.g. after a stop)."""
        self._qp = None
        self._last_dq = np.zeros(self.n_joints)
        self._lin = None

    def prepare(self, q: Array, dq_now: Array | None = None, tip_speed_limit_m_s: float | None = None) -> None:
        """Build the next solve's state-dependent half now (e.g. while the frame is still on its way).

        A `solve` with the same q, dq_now and speed limit then only adds the target's terms: the result
        is bit for bit what it would have been without `prepare`. The speed defaults to the last solve's.
        Invalid input is left for `solve` to report.
        """
        q = np.asarray(q, dtype=float)
        previous = self._last_dq if dq_now is None else np.asarray(dq_now, dtype=float)
        speed = self._last_speed if tip_speed_limit_m_s is None else float(tip_speed_limit_m_s)
        n = self.n_joints
        if q.shape != (n,) or previous.shape != (n,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(previous))):
            return
        if math.isfinite(speed) and speed > 0:
            self._linearization(q, previous, speed, prepared=True)

    def _linearization(self, q: Array, previous: Array, speed: float, prepared: bool = False) -> _Linearization:
        """The state-dependent half of the QP at (q, previous, speed): the cached one when the key matches."""
        key = q.tobytes() + previous.tobytes() + np.float64(speed).tobytes()
        lin = self._lin
        if lin is not None and lin.key == key:
            if not prepared:
                self.prepared_hits += 1
            return lin
        s, n, horizon = self.settings, self.n_joints, self.settings.horizon
        # With a command latency, the commands already sent move the robot first: plan from where they lead.
        if s.latency_steps:
            q = q + previous * s.dt_s * s.latency_steps
        kin = self.robot.kinematics(q)
        rcm_vec = self.robot.rcm_error(kin)
        um = 1e6  # every length row and cost is in micrometres
        v_lim = self.robot.v_limit
        per_step = kin.tip_jacobian * (um * s.dt_s) * v_lim[None, :]  # µm of tip travel per step per unit z
        step_um = speed * s.dt_s * um  # one step of travel at the speed limit
        tip_steps = _kron(self._lower_steps, per_step)  # (3N x nB): tip displacement after each step
        w_rows = self._weight_rows / step_um**2
        weighted = tip_steps.T * w_rows
        hessian = 2.0 * weighted @ tip_steps + self._regularizer
        offset = np.zeros(self.n_var)
        offset[:n] = previous / v_lim
        # RCM: two components perpendicular to the shaft, hard within the margin, and pulled to zero.
        axis = kin.shaft_axis
        helper = np.array([0.0, 1.0, 0.0]) if abs(axis[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        n1 = _cross(axis, helper)
        n1 /= np.linalg.norm(n1)
        normals = np.vstack([n1, _cross(axis, n1)])
        rcm_step = (normals @ self.robot.rcm_jacobian(kin)) * (um * s.dt_s) * v_lim[None, :]
        c_now = normals @ rcm_vec * um
        rcm_steps = _kron(self._lower_steps, rcm_step)
        c_all = np.tile(c_now, horizon)
        hessian += 2.0 * s.rcm_weight * rcm_steps.T @ rcm_steps
        bound = s.rcm_tolerance_m * s.rcm_margin / math.sqrt(2.0) * um
        end_steps = (self._block_ends + 1)[:, None]
        rcm_allow = np.maximum(bound, np.abs(c_now)[None, :] - end_steps * s.rcm_recovery_m_per_step * um).reshape(-1)
        c_rep = np.tile(c_now, len(self.blocks))
        # Acceleration between blocks: a block change of m steps may change velocity by a·dt per step.
        accel_lo, accel_hi = -self._accel.copy(), self._accel.copy()
        accel_lo[:n] += previous / v_lim
        accel_hi[:n] += previous / v_lim
        hessian.setflags(write=False)
        lin = _Linearization(
            key=key, kin=kin, rcm_now=float(np.linalg.norm(rcm_vec)), step_um=step_um, per_step=per_step,
            tip_steps=tip_steps, tip_ends=_kron(self._lower_ends, per_step), weighted=weighted, hessian=hessian,
            smooth_gradient=2.0 * s.smoothness_weight * self._difference.T @ offset,
            rcm_gradient=2.0 * s.rcm_weight * rcm_steps.T @ c_all, rcm_rows=_kron(self._lower_ends, rcm_step),
            rcm_lower=-rcm_allow - c_rep, rcm_upper=rcm_allow - c_rep, end_steps=end_steps,
            accel_lo=accel_lo, accel_hi=accel_hi,
            q_lo=np.tile(np.minimum(self.robot.q_lower - q, 0.0) / (v_lim * s.dt_s), len(self.blocks)),
            q_hi=np.tile(np.maximum(self.robot.q_upper - q, 0.0) / (v_lim * s.dt_s), len(self.blocks)))
        self._lin = lin
        return lin

    def _zero(self, status: MpcStatus, message: str, started: float, rcm: float) -> MpcResult:
        self._last_dq = np.zeros(self.n_joints)
        self._qp = None
        _log.warning("mpc_zero_velocity", status=status.value, reason=message)
        return MpcResult(np.zeros(self.n_joints), status, (time.perf_counter() - started) * 1e6, 0, rcm,
                         np.zeros((self.settings.horizon, 3)), message)

    def _new_qp(self, hessian: Array, gradient: Array, c_mat: Array, lower_b: Array, upper_b: Array,
                v_box: Array) -> proxsuite.proxqp.dense.QP:
        """A fresh dense ProxQP problem with this controller's settings (kept for warm starts)."""
        s = self.settings
        qp = proxsuite.proxqp.dense.QP(self.n_var, 0, self.n_in, True)
        qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.settings.eps_abs = s.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = s.max_iter
        qp.settings.verbose = False
        qp.settings.compute_timings = True
        qp.init(hessian, gradient, None, None, c_mat, lower_b, upper_b, -v_box, v_box)
        self._qp = qp
        return qp

    def solve(self, q: Array, request: MotionRequest, dq_now: Array | None = None) -> MpcResult:
        """Compute the joint velocity to command now (blocks for one QP solve, ~100 µs)."""
        started = time.perf_counter()
        self.solves += 1
        s, n, horizon = self.settings, self.n_joints, self.settings.horizon
        q = np.asarray(q, dtype=float)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            return self._zero(MpcStatus.INVALID_INPUT, f"q must be {n} finite numbers, got {q!r}", started, math.nan)
        target = np.asarray(request.target_m, dtype=float)
        if target.shape == (3,):
            target = np.tile(target, (horizon, 1))
        if target.shape != (horizon, 3) or not np.all(np.isfinite(target)):
            return self._zero(MpcStatus.INVALID_INPUT,
                              f"target_m must be (3,) or ({horizon}, 3) finite metres, got shape {target.shape}",
                              started, math.nan)
        speed = s.tip_speed_limit_m_s if request.tip_speed_limit_m_s is None else request.tip_speed_limit_m_s
        if not (math.isfinite(speed) and speed > 0):
            return self._zero(MpcStatus.INVALID_INPUT, f"tip speed limit must be > 0, got {speed}", started, math.nan)
        previous = self._last_dq if dq_now is None else np.asarray(dq_now, dtype=float)
        if previous.shape != (n,) or not np.all(np.isfinite(previous)):
            previous = np.zeros(n)
        self._last_speed = speed

        lin = self._linearization(q, previous, speed)
        kin, per_step, tip_steps, step_um = lin.kin, lin.per_step, lin.tip_steps, lin.step_um
        um, v_lim, rcm_now, end_steps = 1e6, self.robot.v_limit, lin.rcm_now, lin.end_steps
        # A far reference is pulled in to 1.5 horizons of travel: same direction, same full-speed motion,
        # but a cost whose scale does not grow with the distance (which would stall the solver).
        offsets = (target - kin.tip_m) * um
        lengths = np.linalg.norm(offsets, axis=1, keepdims=True)
        offsets = offsets * np.minimum(1.0, 1.5 * horizon * step_um / np.maximum(lengths, 1e-12))
        residual = offsets.reshape(-1)
        gradient = -2.0 * lin.weighted @ residual - lin.smooth_gradient
        gradient += lin.rcm_gradient
        hessian = lin.hessian
        # Path (plane / line): hard within a small band and pulled to zero; unused rows are unbounded.
        path_normals = np.zeros((2, 3))
        n_path = request.path.normals.shape[0]
        path_normals[:n_path] = request.path.normals
        path_dev = np.zeros(2)
        path_dev[:n_path] = request.path.deviation_m(kin.tip_m) * um
        path_step = path_normals @ per_step
        if n_path:
            path_steps = _kron(self._lower_steps, path_step)
            hessian = hessian.copy()  # the linearization's stays as it was, for the next request
            hessian += 2.0 * s.path_weight * path_steps.T @ path_steps
            gradient += 2.0 * s.path_weight * path_steps.T @ np.tile(path_dev, horizon)
        # A tip off its path returns at most 1 µm a step, and never faster than the lateral speed allowance.
        path_recovery_um = min(1.0, 0.5 * _SPEED_FRACTIONS[1] * step_um)
        shrinking = np.abs(path_dev)[None, :] - end_steps * path_recovery_um
        path_allow = np.where(np.arange(2)[None, :] < n_path, np.maximum(s.path_tolerance_m * um, shrinking),
                              np.inf).reshape(-1)
        p_rep = np.tile(path_dev, len(self.blocks))
        # Tip speed polytope, first axis towards the end of the reference.
        heading = target[-1] - kin.tip_m
        if np.linalg.norm(heading) < 1e-9:
            heading = np.array([1.0, 0.0, 0.0])
        e1 = heading / np.linalg.norm(heading)
        aux = np.array([0.0, 0.0, 1.0]) if abs(e1[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e2 = _cross(e1, aux)
        e2 /= np.linalg.norm(e2)
        speed_frame = np.vstack([e1, e2, _cross(e1, e2)])
        speed_bound = np.tile(step_um * _SPEED_FRACTIONS, len(self.blocks))
        # Workspace and floor; bounds never cut off where the tip already is.
        ws_min = np.array(s.workspace_min_m, dtype=float)
        ws_max = np.array(s.workspace_max_m, dtype=float)
        if request.floor_z_m is not None:
            ws_min[2] = max(ws_min[2], request.floor_z_m)
        ws_lo = np.tile((np.minimum(ws_min, kin.tip_m) - kin.tip_m) * um, len(self.blocks))
        ws_hi = np.tile((np.maximum(ws_max, kin.tip_m) - kin.tip_m) * um, len(self.blocks))

        c_mat, lower_b, upper_b, r = self._c_mat, self._lower_b, self._upper_b, self._row_slices
        c_mat[r["rcm"]] = lin.rcm_rows
        c_mat[r["speed"]] = _kron(self._block_eye, speed_frame @ per_step)
        c_mat[r["workspace"]] = lin.tip_ends
        c_mat[r["path"]] = _kron(self._lower_ends, path_step)
        lower_b[r["rcm"]], upper_b[r["rcm"]] = lin.rcm_lower, lin.rcm_upper
        lower_b[r["joint"]], upper_b[r["joint"]] = lin.q_lo, lin.q_hi
        lower_b[r["accel"]], upper_b[r["accel"]] = lin.accel_lo, lin.accel_hi
        lower_b[r["speed"]], upper_b[r["speed"]] = -speed_bound, speed_bound
        lower_b[r["workspace"]], upper_b[r["workspace"]] = ws_lo, ws_hi
        lower_b[r["path"]], upper_b[r["path"]] = -path_allow - p_rep, path_allow - p_rep
        v_box = self._v_box

        qp = self._qp
        if qp is None:
            qp = self._new_qp(hessian, gradient, c_mat, lower_b, upper_b, v_box)
        else:
            qp.update(hessian, gradient, None, None, c_mat, lower_b, upper_b, -v_box, v_box)
        qp.solve()
        status = qp.results.info.status
        if status != proxsuite.proxqp.PROXQP_SOLVED:
            # Warm-started from the previous tick, ProxQP now and then declares a feasible QP infeasible
            # (seen: navigation stopped by a "primal infeasible" that a cold solve of the same QP solved).
            # Only a cold solve's verdict counts.
            qp = self._new_qp(hessian, gradient, c_mat, lower_b, upper_b, v_box)
            qp.solve()
            self.cold_restarts += 1
        info = qp.results.info
        status = info.status
        solution = np.array(qp.results.x)
        if status in (proxsuite.proxqp.PROXQP_PRIMAL_INFEASIBLE, proxsuite.proxqp.PROXQP_DUAL_INFEASIBLE):
            return self._zero(MpcStatus.INFEASIBLE, f"QP infeasible ({status})", started, rcm_now)
        if status != proxsuite.proxqp.PROXQP_SOLVED or not np.all(np.isfinite(solution)):
            return self._zero(MpcStatus.NOT_CONVERGED, f"QP not solved ({status}, {info.iter} iterations)",
                              started, rcm_now)
        dq = np.clip(solution[:n], -1.0, 1.0) * v_lim
        self._last_dq = dq
        predicted = kin.tip_m + (tip_steps @ solution).reshape(horizon, 3) / um
        return MpcResult(dq, MpcStatus.SOLVED, (time.perf_counter() - started) * 1e6, int(info.iter), rcm_now,
                         predicted, qp_time_us=float(info.run_time))
