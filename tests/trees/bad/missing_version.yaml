root:
  skill: Move
