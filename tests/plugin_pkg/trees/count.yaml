version: 1
name: count
root:
  guard: budget
  while:
    - condition: TickBudget
      params: {max_ticks: 10}
  child:
    skill: CountTicks
    name: counter
    params: {ticks: 4}
