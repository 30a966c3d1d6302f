"""Evaluation of perception against the simulator's truth: tip localization, contact detection.

Evaluation code may read ground truth (the `sim_truth` stream) — the executive's perception never does.
Every run is a real simulator process over Zenoh in lockstep (`harness.SimHarness`).
"""
