version: 1
root:
  sequence: main
  memory: true
  children:
    - skill: WaitForGoal
    - skill: Move
    - skill: Move
      name: fast
      params:
        speed_mm_s: 12.0
