# The paper's protocol (Kim et al., "Micromanipulation in Surgery"): goal → navigate → lower until
# contact → insert until puncture → hold for infusion → retract, with safety guards around every motion.
# Format: docs/trees.md. Run: rvc-bt run trees/cannulation.yaml [--seed N] [--goal X,Y]
version: 1
name: cannulation
params:                        # protocol knobs; variants include this file with other values
  navigate_height_mm: 0.25     # navigate this far above the nominal retina, then lower (veins reach 0.12)
  lower_speed_mm_s: 0.1
  insert_speed_mm_s: 0.2      # the speed the puncture CNN is evaluated at (rvc-bt eval puncture)
  hold_s: 2.0                  # infusion time
root:
  sequence: cannulation
  memory: true
  children:
    - skill: WaitForGoal
      name: goal

    - guard: navigate_safely
      while:
        - {condition: RobotOK, name: robot_ok_navigate}
        - {condition: FrameFresh, name: frame_fresh_navigate}
        - {condition: RCMWithin, name: rcm_navigate}
      child:
        skill: Navigate
        name: navigate
        params: {height_mm: "${navigate_height_mm}", speed_mm_s: 1.0, tolerance_px: 0.3}

    - guard: lower_safely
      while:
        - {condition: RobotOK, name: robot_ok_lower}
        - {condition: FrameFresh, name: frame_fresh_lower}
        - {condition: RCMWithin, name: rcm_lower}
      child:
        skill: LowerUntilContact
        name: lower
        params: {speed_mm_s: "${lower_speed_mm_s}", max_travel_mm: 0.6}

    - guard: insert_safely
      while:
        - {condition: RobotOK, name: robot_ok_insert}
        - {condition: FrameFresh, name: frame_fresh_insert}
        - {condition: RCMWithin, name: rcm_insert}
        - {condition: InsertionWithin, name: depth_budget, params: {max_depth_um: 320}}
      child:
        skill: InsertUntilPuncture
        name: insert
        params: {speed_mm_s: "${insert_speed_mm_s}", max_depth_um: 300}

    - guard: hold_safely
      while:
        - {condition: RobotOK, name: robot_ok_hold}
      child:
        skill: Hold
        name: infuse
        params: {duration_s: "${hold_s}"}

    - guard: retract_safely
      while:
        - {condition: RobotOK, name: robot_ok_retract}
        - {condition: RCMWithin, name: rcm_retract}
      child:
        skill: Retract
        name: retract
        params: {speed_mm_s: 0.5, height_mm: 0.5}

abort:
  include: abort_policy.yaml
  name: abort
