"""Control: the RCM-constrained model-predictive controller that produces every joint-velocity command."""
