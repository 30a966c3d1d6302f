version: 1
root:
  sequence: a
  memory: true
  children:
    - include: cycle_b.yaml
