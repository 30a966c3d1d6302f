"""`bench soak`: consecutive trials in one process against one kept simulator (real processes, Zenoh)."""

from __future__ import annotations

from pathlib import Path

import pytest
from zenoh_util import REPO_ROOT

from rvc_bt.bench.soak import soak
from rvc_bt.errors import UsageError
from rvc_bt.recording.reader import read_recording

pytestmark = pytest.mark.timeout(300)


def test_two_trials_are_judged_like_run_and_their_recordings_read_back(tmp_path: Path) -> None:
    report = soak(2, 1002, REPO_ROOT / "trees/cannulation.yaml", out_dir=tmp_path)
    assert report["trials"] == 2
    assert report["successes"] + len(report["failures"]) + len(report["errors"]) == 2
    assert report["errors"] == [] and report["recordings_lost"] == []
    assert report["recordings_readable"] == 2
    assert report["successes"] == 2, report["failures"]  # eye 1002: a clean cannulation (tests/test_faults.py)
    assert report["double_punctures"] == 0 and report["tissue_damage"] == 0
    rss = report["rss_mb"]
    assert len(rss["per_trial"]) == 2 and 0 < rss["after_first"] <= rss["max"]
    assert report["within_bound"] == (rss["growth_after_first"] <= report["rss_growth_bound_mb"])
    recordings = sorted(tmp_path.glob("*.mcap"))
    assert [p.name for p in recordings] == ["trial_1002.mcap", "trial_1003.mcap"]
    meta = read_recording(recordings[1]).meta
    assert meta.get("bench") == "soak" and str(meta.get("soak_index")) == "1", meta


def test_zero_trials_is_refused_before_anything_starts() -> None:
    with pytest.raises(UsageError, match="trials must be >= 1"):
        soak(0, 1, REPO_ROOT / "trees/cannulation.yaml")
