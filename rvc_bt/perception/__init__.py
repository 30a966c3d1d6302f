"""Perception on pixels only: needle-tip localization, camera–robot calibration, NCC contact detection.

Nothing here imports `sim` or reads simulator truth: inputs are frames (BGR images), the camera info's
px/mm prior and the robot's own kinematics.
"""
