version: 2
root:
  skill: Move
