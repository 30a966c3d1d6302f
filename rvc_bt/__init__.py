"""rvc-bt: a behaviour-tree task executive for autonomous retinal vein cannulation."""

__version__ = "0.1.0"
