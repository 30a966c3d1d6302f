version: 1
root:
  sequence: main
  memory: true
  children:
    - skill: RobotOK
