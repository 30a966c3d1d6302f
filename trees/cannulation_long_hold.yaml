# Variant: the paper's protocol with a 30 s infusion hold (everything else as in cannulation.yaml).
version: 1
name: cannulation_long_hold
root:
  include: cannulation.yaml
  name: cannulation_long_hold
  params: {hold_s: 30.0}

abort:
  include: abort_policy.yaml
  name: abort
