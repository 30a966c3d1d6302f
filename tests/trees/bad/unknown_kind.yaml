version: 1
root:
  sequence: main
  memory: true
  children:
    - skill: Move
    - sequense: later
      memory: true
      children: [{skill: Move, name: m2}]
