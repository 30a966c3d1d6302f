version: 1
root:
  - skill: Move
