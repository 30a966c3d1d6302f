version: 1
root:
  sequence: main
  selector: other
  memory: true
  children: [{skill: Move}]
