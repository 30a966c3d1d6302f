version: 1
root:
  timeout: limit
  duration_s: 5
  child:
    - skill: Move
    - skill: Stay
