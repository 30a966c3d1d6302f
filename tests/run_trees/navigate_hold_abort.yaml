# A long trial with an abort policy, for Ctrl-C from a terminal: navigate, hold a minute; on an interrupt
# the abort policy retracts (it needs the simulator to outlive the signal).
version: 1
name: navigate_hold_abort
root:
  sequence: navigate_hold_abort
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
abort:
  include: ../../trees/abort_policy.yaml
  name: abort
