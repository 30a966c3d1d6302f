version: 1
name: insert
params: {speed_mm_s: 0.1, depth_mm: 0.2}
root:
  sequence: insert_phase
  memory: true
  children:
    - skill: Move
      name: insert_move
      params: {speed_mm_s: "${speed_mm_s}", distance_mm: "${depth_mm}"}
    - failure_is_success: retract_anyway
      child:
        skill: Move
        name: retract
        params: {succeed: false, ticks: 1}
