version: 1
root:
  sequence: main
  memory: true
  children:
    - include: nowhere.yaml
