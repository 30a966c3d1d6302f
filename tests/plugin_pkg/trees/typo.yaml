version: 1
root:
  skill: CountTiks
