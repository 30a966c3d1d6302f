version: 1
root:
  guard: g
  while: [{condition: Broken}]
  child: {skill: CountTicks}
