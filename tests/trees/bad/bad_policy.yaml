version: 1
root:
  parallel: watch
  policy: success_on_won
  children: [{skill: Move}]
