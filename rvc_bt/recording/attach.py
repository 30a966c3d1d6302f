"""Wire a recorder into a trial: `RecordingAttachment(path, meta)` is the `attach` hook `run_trial` calls
with (link, context, trial_id) just before the loop starts; it returns the Executive's `on_tick`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rvc_bt.recording.writer import TrialRecorder


class RecordingAttachment:
    """Creates the TrialRecorder on the trial's own session once the devices are known; `close(outcome)`."""

    def __init__(self, path: Path, meta: dict[str, Any]) -> None:
        self.path = path
        self.meta = meta
        self.recorder: TrialRecorder | None = None

    def __call__(self, link: Any, context: Any, trial_id: str) -> Any:
        model = context.model
        meta = {**self.meta, "trial_id": trial_id, "px_per_mm": context.camera.px_per_mm,
                "goal_px": list(context.goal_px) if context.goal_px else None}
        self.recorder = TrialRecorder(self.path, link.session, link.keys, meta,
                                      tip_position=lambda q: model.kinematics(q).tip_m)
        return self.recorder.on_tick

    def close(self, outcome: dict[str, Any] | None = None) -> None:
        """Finish the file (with the run summary as the trial_end event); safe when nothing was recorded."""
        if self.recorder is not None:
            self.recorder.close(outcome)
