version: 1
root:
  guard: safe
  while:
    - skill: Move
  child:
    skill: Stay
