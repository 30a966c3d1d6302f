"""Offline dataset generators: clips rendered from the simulator with labels from its ground truth.

Offline code only: it may import `sim` and read truth, which the executive never does (see the boundary test).
"""
