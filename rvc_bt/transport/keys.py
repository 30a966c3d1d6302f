"""Every Zenoh key expression of rvc-bt under one namespace (docs/design.md's key table, docs/wire.md).

Build keys only through `Keys`, so a changed namespace (`--ns`) reaches every publisher and subscriber.
"""

from __future__ import annotations

from rvc_bt.errors import UsageError

DEFAULT_NS = "rvc"
_FORBIDDEN = set("*$#?") | {" ", "\t", "\n", "\r"}


def validate_ns(ns: str) -> str:
    """Return `ns` if it can prefix a concrete key expression; raise UsageError naming the problem."""
    if not isinstance(ns, str) or not ns:
        raise UsageError(f"namespace: expected a non-empty string, got {ns!r}")
    bad = sorted({ch for ch in ns if ch in _FORBIDDEN})
    if bad:
        raise UsageError(
            f"namespace {ns!r}: contains forbidden characters {bad!r} (no '*', '$', '#', '?', spaces)"
        )
    if ns.startswith("/") or ns.endswith("/") or "//" in ns:
        raise UsageError(f"namespace {ns!r}: must not start or end with '/' or contain an empty chunk '//'")
    return ns


class Keys:
    """All key expressions of one rvc-bt system, e.g. `Keys("rvc").frame == "rvc/camera/frame"`."""

    def __init__(self, ns: str = DEFAULT_NS) -> None:
        self.ns: str = validate_ns(ns)
        self.frame: str = f"{ns}/camera/frame"
        self.camera_info: str = f"{ns}/camera/info"
        self.robot_state: str = f"{ns}/robot/state"
        self.robot_command: str = f"{ns}/robot/command"
        self.robot_description: str = f"{ns}/robot/description"
        self.estop: str = f"{ns}/estop"
        self.ui_goal: str = f"{ns}/ui/goal"
        self.bt_snapshot: str = f"{ns}/bt/snapshot"
        self.sim_truth: str = f"{ns}/sim/truth"
        self.sim_control: str = f"{ns}/sim/control"

    def all(self) -> dict[str, str]:
        """Map attribute name → key expression for every key (docs and tests iterate this)."""
        return {name: value for name, value in vars(self).items() if name != "ns"}

    def __repr__(self) -> str:
        return f"Keys(ns={self.ns!r})"
