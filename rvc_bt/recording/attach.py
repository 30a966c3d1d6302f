"""Wire a recorder into a trial: `RecordingAttachment(path, meta)` is the `attach` hook `run_trial` calls
with (link, context, trial_id) just before the loop starts; it returns the Executive's `on_tick`.

The recorder is evaluation code, so it may ask the simulator what the executive never does: which seed
it runs (`sim_control` `status`). That report wins over the `seed` in `meta` (what the user gave, or None
when nobody said); `meta["seed_source"]` says which it is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import zenoh

from rvc_bt.errors import DeviceError
from rvc_bt.log import get_logger
from rvc_bt.recording.writer import TrialRecorder
from rvc_bt.transport.bus import query
from rvc_bt.transport.codec import JsonMessage
from rvc_bt.transport.keys import Keys

_log = get_logger("recording")
SEED_QUERY_S = 1.0  # a simulator answers in milliseconds; a real robot has no sim_control and costs this once


def simulator_seed(session: zenoh.Session, keys: Keys, timeout_s: float = SEED_QUERY_S) -> int | None:
    """The seed the simulator on `keys` reports (`sim_control` status), None when no simulator answers
    (real devices) or its reply has no integer seed (blocks up to `timeout_s`)."""
    try:
        reply = query(session, keys.sim_control, JsonMessage, timeout_s,
                      request=JsonMessage(kind="sim_control", data={"op": "status"}))
    except DeviceError:
        return None
    seed = reply.data.get("seed")
    return seed if isinstance(seed, int) and not isinstance(seed, bool) else None


def resolve_seed(given: int | None, reported: int | None) -> tuple[int | None, str]:
    """(seed, where it came from): the simulator's report, else the user's --seed, else unknown (None)."""
    if reported is not None:
        if given is not None and given != reported:
            _log.warning("seed_mismatch", given=given, simulator=reported, recorded="simulator's")
        return reported, "simulator"
    if given is not None:
        return given, "--seed"
    return None, "unknown"


class RecordingAttachment:
    """Creates the TrialRecorder on the trial's own session once the devices are known; `close(outcome)`.

    Args:
        path: the .mcap file.
        meta: what was run; its `seed` is the one the user gave (None: not given).
    """

    def __init__(self, path: Path, meta: dict[str, Any]) -> None:
        self.path = path
        self.meta = meta
        self.recorder: TrialRecorder | None = None
        self.seed: int | None = meta.get("seed")
        self.seed_source = "--seed" if self.seed is not None else "unknown"

    def __call__(self, link: Any, context: Any, trial_id: str) -> Any:
        model = context.model
        self.seed, self.seed_source = resolve_seed(self.meta.get("seed"), simulator_seed(link.session, link.keys))
        meta = {**self.meta, "seed": self.seed, "seed_source": self.seed_source, "trial_id": trial_id,
                "px_per_mm": context.camera.px_per_mm,
                "goal_px": list(context.goal_px) if context.goal_px else None}
        self.recorder = TrialRecorder(self.path, link.session, link.keys, meta,
                                      tip_position=lambda q: model.kinematics(q).tip_m)
        return self.recorder.on_tick

    def close(self, outcome: dict[str, Any] | None = None) -> None:
        """Finish the file (with the run summary as the trial_end event); safe when nothing was recorded."""
        if self.recorder is not None:
            self.recorder.close(outcome)
