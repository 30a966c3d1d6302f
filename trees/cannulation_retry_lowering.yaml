# Variant: if lowering sees no contact within its travel budget, go back up to the navigation height,
# re-align with the goal, and lower again (up to 3 attempts) before giving up.
version: 1
name: cannulation_retry_lowering
root:
  sequence: cannulation_retry_lowering
  memory: true
  children:
    - skill: WaitForGoal
      name: goal
    - retry: approach_with_retry
      num_failures: 3
      child:
        sequence: approach
        memory: true
        children:
          - guard: navigate_safely
            while:
              - {condition: RobotOK, name: robot_ok_navigate}
              - {condition: RCMWithin, name: rcm_navigate}
            child:
              skill: Navigate
              name: navigate
              params: {height_mm: 0.25, speed_mm_s: 1.0, tolerance_px: 0.3}
          - guard: lower_safely
            while:
              - {condition: RobotOK, name: robot_ok_lower}
              - {condition: FrameFresh, name: frame_fresh_lower}
              - {condition: RCMWithin, name: rcm_lower}
            child:
              skill: LowerUntilContact
              name: lower
              params: {speed_mm_s: 0.1, max_travel_mm: 0.45}
    - guard: insert_safely
      while:
        - {condition: RobotOK, name: robot_ok_insert}
        - {condition: FrameFresh, name: frame_fresh_insert}
        - {condition: RCMWithin, name: rcm_insert}
        - {condition: InsertionWithin, name: depth_budget, params: {max_depth_um: 320}}
      child:
        skill: InsertUntilPuncture
        name: insert
        params: {speed_mm_s: 0.2, max_depth_um: 300}
    - skill: Hold
      name: infuse
      params: {duration_s: 2.0}
    - skill: Retract
      name: retract
      params: {speed_mm_s: 0.5, height_mm: 0.5}

abort:
  include: abort_policy.yaml
  name: abort
