"""Vein-puncture detection: a recurrent CNN (ResNet-18 → GRU) over 7 Hz-stride windows of tip crops.

Modules: `resnet` (the backbone), `model` (network + training-only decoder), `windows` (crops, windows),
`detector` (shipped weights, p(puncture) per frame, confirmation), `training` (seeded training loop).
"""
