version: 1
root:
  sequence: main
  memory: true
  chidren:
    - skill: Move
