version: 1
root:
  inverter: not
