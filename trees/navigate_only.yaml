# Variant: navigation only — align the tip with the goal at a safe height and stop (no contact, no insertion).
# Useful to check calibration and visual servoing on a new rig.
version: 1
name: navigate_only
root:
  sequence: navigate_only
  memory: true
  children:
    - skill: WaitForGoal
      name: goal
    - guard: navigate_safely
      while:
        - {condition: RobotOK, name: robot_ok}
        - {condition: FrameFresh, name: frame_fresh}
        - {condition: RCMWithin, name: rcm}
      child:
        skill: Navigate
        name: navigate
        params: {height_mm: 0.25, speed_mm_s: 1.0, tolerance_px: 0.3}
