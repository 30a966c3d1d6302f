"""Real Zenoh on loopback: a publisher and queryables in a child process, typed subscribers here.

No mocks: every test opens real sessions on free ports and closes them (and kills children) in finally.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from zenoh_util import child_python, loopback_endpoint, stop_process, wait_for_line, wait_until

from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.model.description import RobotDescription
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber, query, serve
from rvc_bt.transport.codec import CameraInfo, EStop, Frame, JsonMessage, RobotState
from rvc_bt.transport.frame_payload import FramePayload
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, add_transport_arguments, open_session, validate_endpoint

# A device in its own interpreter: publishes frames (pixels = seq) and robot states at ~200 Hz, serves
# camera info, the robot description, and a JSON echo on sim_control, on namespace argv[2].
DEVICE = textwrap.dedent("""
    import sys, time
    import numpy as np
    from rvc_bt.model.description import RobotDescription
    from rvc_bt.transport.bus import TypedPublisher, serve, serve_requests
    from rvc_bt.transport.codec import CameraInfo, Frame, JsonMessage, RobotState
    from rvc_bt.transport.keys import Keys
    from rvc_bt.transport.session import TransportConfig, open_session

    keys = Keys(sys.argv[2])
    session = open_session(TransportConfig(listen=(sys.argv[1],), ns=sys.argv[2]))
    try:
        frames = TypedPublisher(session, keys.frame)
        states = TypedPublisher(session, keys.robot_state)
        info = serve(session, keys.camera_info, lambda: CameraInfo(640, 480, 136.33, 30.0))
        desc = serve(session, keys.robot_description,
                     lambda: RobotDescription("<robot name='r'/>", (-7.71e-3, 0.0, 21.19e-3),
                                              accel_limits=(1.0,)))
        echo = serve_requests(session, keys.sim_control, JsonMessage,
                              lambda m: JsonMessage("ack", {"seed": m.data["seed"] + 1}))
        print("ready", flush=True)
        seq = 0
        while True:
            image = np.full((480, 640, 3), seq % 256, np.uint8)
            frames.put(Frame(seq, seq / 30, 640, 480, "bgr8", 136.33, image))
            states.put(RobotState(seq, seq / 60, (0.001 * seq,) * 5, (0.0,) * 5, "ok"))
            seq += 1
            time.sleep(0.005)
    finally:
        session.close()
""")


def _linked(session: zenoh.Session, timeout_s: float) -> bool:
    """Whether `session` has a peer within `timeout_s`."""
    return wait_until(lambda: len(list(session.info.peers_zid())) > 0, timeout_s)


@pytest.fixture()
def endpoint() -> str:
    return loopback_endpoint()


@pytest.fixture()
def device(endpoint: str) -> Iterator[subprocess.Popen[str]]:
    with child_python([*["-c", DEVICE], endpoint, "testns"]) as proc:
        wait_for_line(proc, "ready", timeout_s=20.0)
        yield proc


@pytest.fixture()
def session(endpoint: str) -> Iterator[zenoh.Session]:
    s = open_session(TransportConfig(connect=(endpoint,), ns="testns"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture()
def pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two sessions in this process, linked over TCP on loopback (still real Zenoh)."""
    ep = loopback_endpoint()
    a = open_session(TransportConfig(listen=(ep,)))
    try:
        b = open_session(TransportConfig(connect=(ep,)))
        try:
            assert _linked(b, 5.0), "sessions did not link"
            yield a, b
        finally:
            b.close()
    finally:
        a.close()


# ------------------------------------------------------------------------------------------ across processes


def test_frames_and_states_from_a_child_process(device: subprocess.Popen[str],
                                                session: zenoh.Session) -> None:
    keys = Keys("testns")
    with TypedSubscriber(session, keys.frame, Frame) as frames, \
            TypedSubscriber(session, keys.robot_state, RobotState) as states:
        first = frames.wait_first(10.0)
        assert first is not None, "no frame from the child device"
        later = frames.wait_for(lambda f: f.seq >= first.seq + 10, 5.0)
        state = states.wait_for(lambda s: s.seq >= 5, 5.0)
    assert later is not None and state is not None
    assert later.image.shape == (480, 640, 3)
    assert np.all(later.image == later.seq % 256), "pixels must match the child's seq"
    assert later.stamp_s == pytest.approx(later.seq / 30)
    assert state.q == pytest.approx((0.001 * state.seq,) * 5)
    assert frames.errors == 0 and states.errors == 0
    assert frames.received >= 11


def test_queryables_in_a_child_answer_here(device: subprocess.Popen[str], session: zenoh.Session) -> None:
    keys = Keys("testns")
    info = query(session, keys.camera_info, CameraInfo, timeout_s=5.0)
    assert info == CameraInfo(640, 480, 136.33, 30.0)
    desc = query(session, keys.robot_description, RobotDescription, timeout_s=5.0)
    assert desc.trocar_m == pytest.approx((-7.71e-3, 0.0, 21.19e-3)) and desc.accel_limits == (1.0,)
    ack = query(session, keys.sim_control, JsonMessage, timeout_s=5.0,
                request=JsonMessage("reset", {"seed": 41}))
    assert ack == JsonMessage("ack", {"seed": 42})


def test_query_of_the_wrong_kind_names_key_and_kinds(device: subprocess.Popen[str],
                                                     session: zenoh.Session) -> None:
    with pytest.raises(DeviceError) as err:
        query(session, Keys("testns").camera_info, RobotState, timeout_s=5.0)
    assert "testns/camera/info" in str(err.value) and "CameraInfo" in str(err.value)


def test_a_server_error_reaches_the_querier(device: subprocess.Popen[str], session: zenoh.Session) -> None:
    # The echo handler reads data["seed"]: a request without it raises KeyError in the child.
    with pytest.raises(DeviceError) as err:
        query(session, Keys("testns").sim_control, JsonMessage, timeout_s=5.0,
              request=JsonMessage("reset", {}))
    assert "KeyError" in str(err.value) and "testns/sim/control" in str(err.value)


def test_child_exit_is_seen_as_silence(endpoint: str, session: zenoh.Session) -> None:
    with child_python([*["-c", DEVICE], endpoint, "testns"]) as proc:
        wait_for_line(proc, "ready", timeout_s=20.0)
        with TypedSubscriber(session, Keys("testns").robot_state, RobotState) as states:
            assert states.wait_first(10.0) is not None
            stop_process(proc)
            time.sleep(0.3)
            count = states.received
            time.sleep(0.3)
            assert states.received == count, "no messages after the device exited"
            age = states.age_s()
            assert age is not None and age >= 0.3


# ------------------------------------------------------------------------------------------ robustness


def test_garbage_is_counted_and_good_messages_keep_coming(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = pair
    key = Keys().estop
    with TypedSubscriber(b, key, EStop) as sub, TypedPublisher(a, key) as pub:
        time.sleep(0.2)  # let the subscription reach the publisher's session
        pub.put(EStop(True, "pedal", 1.0))
        assert sub.wait_for(lambda m: m.stamp_s == 1.0, 5.0) is not None
        for junk in (b"", b"junk", bytes(1000), b"RVCW\x01\x00\x06\x00\xff\xff\xff\xff"):
            pub.put_raw(junk)
        pub.put(EStop(False, "console", 2.0))
        latest = sub.wait_for(lambda m: m.stamp_s == 2.0, 5.0)
        assert latest == EStop(False, "console", 2.0)
        assert wait_until(lambda: sub.errors == 4, 2.0), f"errors={sub.errors}"
        assert sub.received == 2
        assert sub.last_error is not None and "EStop" in str(sub.last_error)


def test_put_raw_sends_a_buffer_as_it_was_when_put_so_it_may_be_reused_at_once(
        pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """The simulator draws each frame into a reused payload buffer (`FramePayload`): Zenoh must have
    copied it when put returns, or a frame overwritten right after its put would arrive changed."""
    a, b = pair
    key = Keys().frame
    seen: dict[int, tuple[int, int]] = {}

    def keep(frame: Frame) -> None:
        seen[frame.seq] = (int(frame.image.min()), int(frame.image.max()))

    with TypedSubscriber(b, key, Frame, on_message=keep) as sub, TypedPublisher(a, key) as pub:
        time.sleep(0.2)
        slot = FramePayload(640, 480)
        for seq in range(5):
            slot.start(seq, seq / 30, 136.33)[...] = 10 + seq
            pub.put_raw(slot.payload)
            slot.image[...] = 255  # scribbled over at once, as the next frame would
        assert wait_until(lambda: len(seen) == 5, 5.0), f"received={sub.received}"
        assert seen == {seq: (10 + seq, 10 + seq) for seq in range(5)}
        assert pub.published == 5 and sub.errors == 0


def test_a_raising_callback_is_counted_and_does_not_stop_delivery(
        pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = pair
    key = Keys().ui_goal
    seen: list[float] = []

    def callback(m: EStop) -> None:
        if m.stamp_s == 1.0:
            raise RuntimeError("user bug")
        seen.append(m.stamp_s)

    with TypedSubscriber(b, key, EStop, on_message=callback) as sub, TypedPublisher(a, key) as pub:
        time.sleep(0.2)
        for stamp in (1.0, 2.0, 3.0):
            pub.put(EStop(True, "x", stamp))
        assert sub.wait_for(lambda m: m.stamp_s == 3.0, 5.0) is not None
        assert wait_until(lambda: seen == [2.0, 3.0], 2.0), seen
        assert sub.callback_errors == 1 and sub.errors == 0


def test_the_arrival_hook_runs_before_decoding_and_sees_garbage_too(
        pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """`on_arrival` stamps a sample before the subscriber copies or decodes it (what `bench latency`
    measures from), for every sample; a raising hook is counted and decoding goes on."""
    a, b = pair
    key = Keys().estop
    arrivals: list[tuple[float, bool, bytes]] = []
    with TypedSubscriber(b, key, EStop) as sub, TypedPublisher(a, key) as pub:
        def hook(stamp: float, payload: zenoh.ZBytes) -> None:
            arrivals.append((stamp, sub.latest() is None, payload.to_bytes()))
            if len(arrivals) == 2:
                raise RuntimeError("hook bug")

        sub.on_arrival = hook
        time.sleep(0.2)
        before = time.perf_counter()
        pub.put(EStop(True, "pedal", 1.0))
        assert sub.wait_for(lambda m: m.stamp_s == 1.0, 5.0) is not None
        pub.put_raw(b"junk")
        pub.put(EStop(False, "pedal", 2.0))
        assert sub.wait_for(lambda m: m.stamp_s == 2.0, 5.0) is not None
    assert len(arrivals) == 3
    assert before <= arrivals[0][0] and arrivals[0][1]  # stamped before the first message was stored
    assert arrivals[1][2] == b"junk"
    assert sub.callback_errors == 1 and sub.errors == 1 and sub.received == 2


def test_wait_for_times_out_and_close_wakes_it(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    _, b = pair
    sub = TypedSubscriber(b, Keys().robot_state, RobotState)
    t0 = time.monotonic()
    assert sub.wait_for(lambda m: True, 0.2) is None
    assert 0.15 < time.monotonic() - t0 < 2.0
    sub.close()
    sub.close()  # idempotent


def test_query_with_nobody_answering_names_the_key(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    _, b = pair
    t0 = time.monotonic()
    with pytest.raises(DeviceError) as err:
        query(b, "rvc/robot/description", RobotDescription, timeout_s=0.3)
    assert "rvc/robot/description" in str(err.value) and "nobody answered" in str(err.value)
    assert time.monotonic() - t0 < 3.0


def test_serve_in_the_same_process_pair(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = pair
    calls: list[int] = []

    def reply() -> CameraInfo:
        calls.append(1)
        return CameraInfo(64, 48, 10.0, 30.0)

    queryable = serve(a, "rvc/camera/info", reply)
    try:
        assert query(b, "rvc/camera/info", CameraInfo, 5.0) == CameraInfo(64, 48, 10.0, 30.0)
        assert calls == [1]
    finally:
        queryable.undeclare()


def test_publish_after_close_is_a_device_error(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, _ = pair
    pub = TypedPublisher(a, "rvc/estop")
    pub.close()
    with pytest.raises(DeviceError, match="rvc/estop"):
        pub.put(EStop(True, "x", 0.0))


# ------------------------------------------------------------------------------------------ sessions


@pytest.mark.parametrize("endpoint", ["bogus", "tcp:127.0.0.1:7447", "127.0.0.1:7447", "tcp/ 1.2.3.4:5"])
def test_bad_endpoint_is_a_usage_error_naming_it(endpoint: str) -> None:
    with pytest.raises(UsageError) as err:
        open_session(TransportConfig(connect=(endpoint,)))
    assert repr(endpoint) in str(err.value) and "connect" in str(err.value)


@pytest.mark.parametrize(("endpoint", "words"), [
    ("tcp/127.0.0.1:99999", "port 99999 is outside 1..65535"),
    ("tcp/127.0.0.1:0", "port 0 is outside 1..65535"),
    ("tcp/[::1]:70000", "port 70000 is outside 1..65535"),
    ("udp/127.0.0.1:65536?iface=lo", "port 65536 is outside 1..65535"),
    ("tcp/127.0.0.1", "expected <host>:<port>"),
], ids=["above-range", "zero", "ipv6-above-range", "udp-with-metadata", "no-port"])
@pytest.mark.parametrize("role", ["listen", "connect"])
def test_an_endpoint_port_outside_1_to_65535_is_a_usage_error_naming_the_flag(
        endpoint: str, words: str, role: str) -> None:
    """docs/wire.md: a malformed endpoint is a UsageError (exit 2), not Zenoh's raw refusal (exit 1)."""
    with pytest.raises(UsageError) as err:
        open_session(TransportConfig(**{role: (endpoint,)}))  # type: ignore[arg-type]
    assert f"--{role} endpoint {endpoint!r}" in str(err.value) and words in str(err.value)


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:1", "tcp/127.0.0.1:65535", "tcp/[::1]:7447",
                                      "tls/localhost:7447", "unixsock-stream/tmp/zenoh.sock"])
def test_valid_endpoints_pass_validation(endpoint: str) -> None:
    assert validate_endpoint(endpoint, role="listen") == endpoint


def test_sim_with_a_port_out_of_range_exits_2_naming_the_flag() -> None:
    proc = subprocess.run([sys.executable, "-m", "sim", "--no-render", "--listen", "tcp/127.0.0.1:99999"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "--listen endpoint 'tcp/127.0.0.1:99999': port 99999 is outside 1..65535" in proc.stderr


def test_missing_config_file_is_a_usage_error_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.json5"
    with pytest.raises(UsageError) as err:
        open_session(TransportConfig(config_file=missing))
    assert str(missing) in str(err.value) and "not found" in str(err.value)


def test_unparsable_config_file_is_a_usage_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(UsageError, match=r"bad\.json5"):
        open_session(TransportConfig(config_file=bad))


def test_listen_endpoint_in_use_is_a_usage_error_naming_it() -> None:
    # bad input (exit 2), as the console's --port in use is: another process holds the port
    ep = loopback_endpoint()
    first = open_session(TransportConfig(listen=(ep,)))
    try:
        with pytest.raises(UsageError) as err:
            open_session(TransportConfig(listen=(ep,)))
        assert f"--listen {ep}: address already in use" in str(err.value)
    finally:
        first.close()


def test_config_file_endpoints_are_used_and_flags_override_them(tmp_path: Path) -> None:
    file_ep, flag_ep = loopback_endpoint(), loopback_endpoint()
    conf = tmp_path / "zenoh.json5"
    conf.write_text(json.dumps({"mode": "peer", "listen": {"endpoints": [file_ep]},
                                "scouting": {"multicast": {"enabled": True}}}))
    listener = open_session(TransportConfig(config_file=conf, listen=(flag_ep,)))
    try:
        for ep, expect_link in ((flag_ep, True), (file_ep, False)):
            probe = open_session(TransportConfig(connect=(ep,)))
            try:
                linked = _linked(probe, 2.0 if expect_link else 1.0)
                assert linked == expect_link, f"{ep}: linked={linked}"
            finally:
                probe.close()
    finally:
        listener.close()


def test_bad_namespace_is_rejected() -> None:
    for ns in ("", "a*b", "a b", "x/$y", "q?", "/lead", "trail/", "a//b"):
        with pytest.raises(UsageError, match="namespace"):
            Keys(ns)
    with pytest.raises(UsageError, match="namespace"):
        open_session(TransportConfig(ns="bad ns"))


def test_keys_follow_the_namespace() -> None:
    keys = Keys("lab2/eye")
    assert keys.frame == "lab2/eye/camera/frame"
    assert keys.sim_control == "lab2/eye/sim/control"
    assert all(v.startswith("lab2/eye/") for v in keys.all().values())
    assert len(set(keys.all().values())) == len(keys.all()) == 10


def test_transport_flags_build_a_config() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_transport_arguments(parser)
    args = parser.parse_args(["--connect", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2",
                              "--listen", "tcp/127.0.0.1:3", "--zenoh-config", "z.json5", "--ns", "x"])
    assert TransportConfig.from_args(args) == TransportConfig(
        connect=("tcp/127.0.0.1:1", "tcp/127.0.0.1:2"), listen=("tcp/127.0.0.1:3",),
        config_file=Path("z.json5"), ns="x")


def test_a_refused_request_is_answered_at_once_not_at_the_queriers_timeout() -> None:
    # The refusal's traceback held the query, so the get only ended at its timeout (review, session 17).
    from rvc_bt.transport.bus import serve_requests
    from rvc_bt.transport.codec import encode

    ep = loopback_endpoint()
    server = open_session(TransportConfig(listen=(ep,)))
    client = open_session(TransportConfig(connect=(ep,)))
    queryable = serve_requests(server, "t/control", JsonMessage, lambda request: request)
    try:
        good = encode(JsonMessage(kind="c", data={"op": "status"}))
        assert wait_until(lambda: any(r.ok is not None for r in client.get("t/control", payload=good,
                                                                             timeout=1.0)), 10.0)
        timeout_s = 30.0
        for payload in (b"junk", b"RVCW\x02\x00\x08\x00\x02\x00\x00\x00{}"):
            began = time.monotonic()
            replies = list(client.get("t/control", payload=payload, timeout=timeout_s))
            took_s = time.monotonic() - began
            assert [r.err is not None for r in replies] == [True], replies
            assert took_s < timeout_s / 2, f"the get ended after {took_s:.1f} s (its timeout: {timeout_s} s)"
    finally:
        queryable.undeclare()
        client.close()
        server.close()
