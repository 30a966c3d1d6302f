version: 1
root:
  parallel: watch
  policy: success_on_selected
  selected: [mvoe]
  children: [{skill: Move}]
