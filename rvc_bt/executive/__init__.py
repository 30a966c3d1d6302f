"""The executive's runtime: device links, the per-tick loop, perception on each frame, snapshots."""
