version: 1
root:
  sequence: b
  memory: true
  children:
    - skill: Move
    - include: cycle_a.yaml
