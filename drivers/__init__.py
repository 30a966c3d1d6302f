"""Device drivers that stand in for the simulator's devices over Zenoh (docs/drivers.md).

`camera_opencv`: a live OpenCV camera; `replay_video`: a video file republished with its timing.
Run them with `python -m drivers camera ...` / `python -m drivers replay FILE ...`.
"""
