"""The one way a skill moves the robot: solve the MPC for a request at the measured state and command it.

A failed solve (infeasible, not converged, invalid) commands zero and is reported to the caller, who
decides whether that fails the skill.
"""

from __future__ import annotations

from rvc_bt.control.mpc import MotionRequest, MpcResult
from rvc_bt.executive.context import Context


def drive(context: Context, request: MotionRequest) -> MpcResult:
    """One control tick towards `request` (blocks for one QP solve)."""
    result = context.mpc.solve(context.robot.q, request, context.robot.dq)
    if result.ok:
        context.robot.command(result.dq, reason="mpc")
    else:
        context.robot.stop(reason=f"mpc {result.status.value}: {result.message}")
    context.shared["mpc_status"] = result.status.value
    context.shared["rcm_error_um"] = round(result.rcm_error_m * 1e6, 3)
    return result
