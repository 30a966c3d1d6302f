"""TruthMonitor over real Zenoh: raw payloads kept in the callback, decoded on the first query."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from zenoh_util import loopback_endpoint, wait_until

from rvc_bt.evaluation.run_summary import TruthMonitor
from rvc_bt.transport.bus import TypedPublisher
from rvc_bt.transport.codec import JsonMessage
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session


@pytest.fixture()
def truth_bus() -> Iterator[tuple[TruthMonitor, TypedPublisher]]:
    """A monitor on one session and a truth publisher on another, connected over loopback."""
    endpoint, keys = loopback_endpoint(), Keys("rvc")
    device = open_session(TransportConfig(listen=(endpoint,)))
    viewer = open_session(TransportConfig(connect=(endpoint,)))
    monitor = TruthMonitor(viewer, keys)
    publisher = TypedPublisher(device, keys.sim_truth, reliable_delivery=True)
    try:
        yield monitor, publisher
    finally:
        monitor.close()
        publisher.close()
        viewer.close()
        device.close()


def test_records_events_and_garbage_are_read_back_in_order(truth_bus: tuple[TruthMonitor, TypedPublisher]) -> None:
    monitor, publisher = truth_bus
    assert publisher.wait_for_subscribers(5.0)
    records = [{"step": k, "stamp_s": k / 60.0, "nominal_tip_m": [0.0, 0.0, 1e-4 - k * 1e-6],
                "rcm_error_m": k * 1e-7, "events": [{"type": "contact", "stamp_s": k / 60.0}] if k == 2 else []}
               for k in range(1, 5)]
    for rec in records[:2]:
        publisher.put(JsonMessage(kind="truth", data=rec))
    publisher.put_raw(b"\x00not a payload")
    publisher.put(JsonMessage(kind="status", data={}))  # another kind on the key: ignored
    for rec in records[2:]:
        publisher.put(JsonMessage(kind="truth", data=rec))
    assert wait_until(lambda: len(monitor.records) == 4, 5.0), monitor.records
    assert [r["step"] for r in monitor.records] == [1, 2, 3, 4]
    assert monitor.malformed == 1
    assert monitor.first_event("contact") == {"type": "contact", "stamp_s": 2 / 60.0}
    assert monitor.count("contact") == 1 and monitor.count("puncture") == 0
    assert monitor.record_at(2.5 / 60.0)["step"] == 2  # type: ignore[index]
    assert monitor.nominal_z_at(3 / 60.0) == 1e-4 - 3e-6
    assert monitor.rcm_error_max_um() == 4e-7 * 1e6


def test_truth_metrics_clone_counts_on_its_own() -> None:
    """SimRig.clone: events counted by a copy's steps stay in the copy."""
    import numpy as np

    from sim.tissue import TissueEvent, TissueStep
    from sim.truth import TruthMetrics

    metrics = TruthMetrics()
    twin = metrics.clone()
    event = TissueEvent("contact", 0.5, (0.0, 0.0, 0.0), 0, 0.0)
    step = TissueStep(tip_m=np.zeros(3), state="contact", force_n=1e-3, vein=0, events=(event,), indentation=None)
    twin.update(np.zeros(3), step, 0.5, 1e-6)
    assert twin.counts["contact"] == 1 and twin.first_contact_s == 0.5
    assert metrics.counts["contact"] == 0 and metrics.first_contact_s is None and metrics.max_force_n == 0.0


def test_a_well_formed_envelope_around_a_bad_record_is_counted_not_kept(
        truth_bus: tuple[TruthMonitor, TypedPublisher]) -> None:
    monitor, publisher = truth_bus
    # `{"events": 5}` on the truth key failed `rvc-bt run` after a successful trial (review, session 17)
    good = {"step": 1, "stamp_s": 1 / 60.0, "nominal_tip_m": [0.0, 0.0, 1e-4], "tip_px": [1.0, 2.0],
            "rcm_error_m": 1e-7, "events": []}
    bad = [{"events": 5}, {**good, "events": [5]}, {**good, "stamp_s": "soon"}, {**good, "nominal_tip_m": [0.0]},
           {**good, "tip_px": "here"}, {**good, "rcm_error_m": [1]}, {**good, "events": [{"type": 3, "stamp_s": 0}]}]
    assert publisher.wait_for_subscribers(5.0)
    for rec in bad:
        publisher.put(JsonMessage(kind="truth", data=rec))
    publisher.put(JsonMessage(kind="truth", data=good))
    assert wait_until(lambda: len(monitor.records) == 1, 5.0), monitor.records
    assert wait_until(lambda: monitor.malformed == len(bad), 5.0), monitor.malformed
    assert monitor.events == [] and monitor.rcm_error_max_um() == 1e-7 * 1e6
