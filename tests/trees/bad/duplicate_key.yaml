version: 1
root:
  skill: Move
  params: {ticks: 2, ticks: 3}
