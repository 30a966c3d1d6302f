version: 1
root:
  sequence: main
  memory: true
  children:
    - skill: Move
    - skill: Move
