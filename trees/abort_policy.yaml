# The abort policy the protocol trees share (included as their `abort:`): when a tree fails, times out or is
# interrupted, retract along the needle axis if the robot and the RCM are fine; otherwise hold still.
version: 1
name: abort_policy
root:
  selector: abort_policy
  memory: true
  children:
    - guard: retract_if_safe
      while:
        - {condition: RobotOK, name: robot_ok_abort}
        - {condition: RCMWithin, name: rcm_abort}
      child:
        skill: Retract
        name: abort_retract
        params: {speed_mm_s: 0.3, height_mm: 0.5}
    - skill: Hold
      name: abort_hold
      params: {duration_s: 0.5}
