# Variant: calibrate the camera–robot map first (a 3x3 grid at 0.4 mm), then run the paper's protocol
# with navigation on the fitted map instead of the camera-info prior.
version: 1
name: calibrate_then_cannulate
root:
  sequence: calibrate_then_cannulate
  memory: true
  children:
    - guard: calibrate_safely
      while:
        - {condition: RobotOK, name: robot_ok_calibrate}
        - {condition: RCMWithin, name: rcm_calibrate}
      child:
        skill: Calibrate
        name: calibrate
        params: {working_height_mm: 0.4, half_extent_mm: 0.8, grid: 3, max_residual_px: 0.5}
    - include: cannulation.yaml
      name: cannulation

abort:
  include: abort_policy.yaml
  name: abort
