# A long trial for interruption tests: navigate, then hold still for a minute.
version: 1
name: navigate_then_hold
root:
  sequence: navigate_then_hold
  memory: true
  children:
    - skill: WaitForGoal
      name: goal
    - skill: Navigate
      name: navigate
      params: {height_mm: 0.25}
    - skill: Hold
      name: hold
      params: {duration_s: 60}
