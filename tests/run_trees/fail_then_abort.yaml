# Navigation that cannot finish in time: the tree fails and the abort policy retracts.
version: 1
name: fail_then_abort
root:
  sequence: fail_then_abort
  memory: true
  children:
    - skill: WaitForGoal
      name: goal
    - skill: Navigate
      name: navigate
      params: {height_mm: 0.25, timeout_s: 0.5}
abort:
  include: ../../trees/abort_policy.yaml
  name: abort
