"""One trial's summary with docs/design.md's `run` keys: what `rvc-bt run --json` writes and each bench trial keeps.

The verdict combines the tree's own result with the simulator's truth where it is known (double puncture,
tissue damage, a false puncture detection or no puncture at all make a failed procedure).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rvc_bt.tree.load import LoadedTree


def trial_summary(seed: int, tree_path: Path | str, tree: Any, result: Any,
                  recording: Path | None) -> dict[str, Any]:
    """docs/design.md's `run` keys (plus status, reason, goal and wall time) of a finished `run_trial`."""
    m = result.metrics
    procedure_ok = procedure_succeeded(result.outcome.success, m, tree_inserts(tree))
    return {
        "outcome": "success" if procedure_ok else "failure",
        "seed": seed,
        "trial_id": result.trial_id,
        "tree": str(tree_path),
        "status": result.outcome.status,
        "reason": result.outcome.reason + truth_verdict(result.outcome.success, procedure_ok, m),
        "goal_px": result.shared.get("goal_px"),
        "goal_given_px": result.shared.get("goal_given_px"),  # the click, when it was moved onto its vein
        "xy_error_um": m.get("xy_error_um"),
        "contact_overshoot_um": m.get("contact_overshoot_um"),
        "puncture_overshoot_um": m.get("puncture_overshoot_um"),
        "duration_s": result.outcome.duration_s,
        "double_puncture": m.get("double_puncture"),
        "false_puncture": m.get("puncture_detected_before_true_puncture"),
        "tissue_damage": m.get("tissue_damage"),
        "rcm_error_max_um": m.get("rcm_error_max_um"),
        "recording": str(recording) if recording is not None else None,
        "wall_s": result.outcome.wall_s,
    }


def truth_verdict(tree_succeeded: bool, procedure_ok: bool, metrics: dict[str, Any]) -> str:
    """Why a tree that succeeded is still a failed procedure, from the simulator's truth ('' otherwise)."""
    if not tree_succeeded or procedure_ok:
        return ""
    found = [text for key, text in (("double_puncture", "double puncture"), ("tissue_damage", "tissue damage"),
                                    ("puncture_detected_before_true_puncture", "false puncture detection"))
             if metrics.get(key)]
    if not found and metrics.get("punctures", 0) < 1:
        found = ["no puncture"]
    return f"; but the simulator's truth shows {', '.join(found)}"


def procedure_succeeded(tree_succeeded: bool, metrics: dict[str, Any], inserts: bool) -> bool:
    """The tree succeeded and, where the simulator's truth is known, it shows a clean cannulation."""
    if not tree_succeeded:
        return False
    if not metrics:  # real devices: the tree's own verdict is all there is
        return True
    if metrics.get("double_puncture") or metrics.get("tissue_damage"):
        return False
    if metrics.get("puncture_detected_before_true_puncture"):
        return False  # the tree stopped inserting on a false detection
    return not inserts or metrics.get("punctures", 0) >= 1


def tree_inserts(tree: Any) -> bool:
    """Whether the loaded tree has an insertion (then a clean procedure needs a true puncture)."""
    return any(type(node).__name__ == "InsertUntilPuncture" for node in tree.nodes.values())


def weights_used(tree: LoadedTree, weights: Path | None) -> str | None:
    """The puncture weights a trial of `tree` loads (None when the tree runs no puncture detector)."""
    from rvc_bt.executive.session import tree_needs
    from rvc_bt.puncture.detector import default_weights_path

    if not tree_needs(tree, "puncture_detector"):
        return None
    return str(weights if weights is not None else default_weights_path())


def provenance(tree_path: Path, tree: LoadedTree, overrides: Sequence[str], weights: Path | None) -> dict[str, Any]:
    """What reproducing a trial needs beside its seed: the tree file (path and SHA-256 of its bytes), the
    `--set` overrides, every node's parameters as run, the weights and the rvc-bt version."""
    import hashlib

    import rvc_bt

    try:
        tree_sha = hashlib.sha256(Path(tree_path).read_bytes()).hexdigest()
    except OSError:
        tree_sha = None
    return {"tree": str(tree_path), "tree_sha256": tree_sha, "overrides": list(overrides),
            "params": tree.parameters(), "weights": weights_used(tree, weights), "rvc_bt_version": rvc_bt.__version__}
