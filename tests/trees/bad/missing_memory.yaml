version: 1
root:
  sequence: main
  children:
    - skill: Move
