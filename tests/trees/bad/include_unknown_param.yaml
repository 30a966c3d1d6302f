version: 1
root:
  sequence: main
  memory: true
  children:
    - include: ../insert.yaml
      params: {speed: 0.2}
