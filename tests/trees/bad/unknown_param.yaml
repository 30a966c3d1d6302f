version: 1
root:
  sequence: main
  memory: true
  children:
    - skill: Move
      params: {sped_mm_s: 0.2}
