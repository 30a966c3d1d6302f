"""Typed publish/subscribe and query/serve on a Zenoh session, through the one codec (docs/wire.md).

A `TypedSubscriber` decodes in Zenoh's callback thread and keeps the latest good message; malformed
payloads and failing user callbacks are counted and logged (rate-limited), never raised into Zenoh.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, Generic, TypeVar

import zenoh

from rvc_bt.errors import DeviceError, WireError
from rvc_bt.log import RateLimitedLog, get_logger
from rvc_bt.transport.codec import decode, encode

M = TypeVar("M")
R = TypeVar("R")

_log = get_logger("transport.bus")


class _Waiter(Generic[M]):
    def __init__(self, predicate: Callable[[M], bool]) -> None:
        self.predicate = predicate
        self.result: M | None = None
        self.done = threading.Event()


class TypedSubscriber(Generic[M]):
    """Subscribe to `key`, decode each payload as `kind`, keep the latest, optionally call `on_message`.

    `on_message` runs on a Zenoh thread: keep it short and thread-safe. Counters: `received` (good
    messages), `errors` (payloads that did not decode; `last_error` holds the latest), `callback_errors`.
    `on_arrival(perf_counter_s, payload)`, when set, runs first, before the payload is even copied: the
    earliest moment this process sees a sample (what `bench latency` stamps a frame's arrival with).
    """

    def __init__(self, session: zenoh.Session, key: str, kind: type[M],
                 on_message: Callable[[M], None] | None = None) -> None:
        self.key = key
        self.kind = kind
        self._on_message = on_message
        self._lock = threading.Lock()
        self._latest: M | None = None
        self._latest_at_s: float | None = None
        self._waiters: list[_Waiter[M]] = []
        self.received = 0
        self.errors = 0
        self.callback_errors = 0
        self.last_error: WireError | None = None
        self._warn = RateLimitedLog(_log)
        self._warn_callback = RateLimitedLog(_log)
        self._closed = False
        self.on_arrival: Callable[[float, zenoh.ZBytes], None] | None = None
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Runs on a Zenoh thread: nothing may escape from here.
        arrival = self.on_arrival
        if arrival is not None:
            try:
                arrival(time.perf_counter(), sample.payload)
            except Exception as exc:
                with self._lock:
                    self.callback_errors += 1
                self._warn_callback.warning("arrival hook raised", key=self.key, error=repr(exc))
        try:
            message = decode(sample.payload.to_bytes(), self.kind)
        except Exception as exc:  # decode never raises; to_bytes may
            message = WireError(f"{self.key}: payload unreadable: {exc}")
        if isinstance(message, WireError):
            with self._lock:
                self.errors += 1
                self.last_error = message
                count = self.errors
            self._warn.warning("malformed payload", key=self.key, kind=self.kind.__name__,
                               error=str(message), errors=count)
            return
        with self._lock:
            self._latest = message
            self._latest_at_s = time.monotonic()
            self.received += 1
            waiters = list(self._waiters)
        for waiter in waiters:
            self._offer(waiter, message)
        if self._on_message is not None:
            try:
                self._on_message(message)
            except Exception as exc:  # a user bug must not kill Zenoh's thread
                with self._lock:
                    self.callback_errors += 1
                self._warn_callback.warning("subscriber callback raised", key=self.key, error=repr(exc),
                                   callback_errors=self.callback_errors)

    def _offer(self, waiter: _Waiter[M], message: M) -> None:
        if waiter.done.is_set():
            return
        try:
            matched = waiter.predicate(message)
        except Exception as exc:  # counted; the waiter keeps waiting
            with self._lock:
                self.callback_errors += 1
            self._warn_callback.warning("wait_for predicate raised", key=self.key, error=repr(exc))
            return
        if matched:
            waiter.result = message
            waiter.done.set()

    def latest(self) -> M | None:
        """The newest good message, or None before the first one."""
        with self._lock:
            return self._latest

    def age_s(self) -> float | None:
        """Seconds (monotonic clock) since the newest good message arrived, or None before the first one."""
        with self._lock:
            return None if self._latest_at_s is None else time.monotonic() - self._latest_at_s

    def wait_for(self, predicate: Callable[[M], bool], timeout_s: float) -> M | None:
        """Block until the latest or a new message satisfies `predicate`; None on timeout or close."""
        waiter: _Waiter[M] = _Waiter(predicate)
        with self._lock:
            current = self._latest
            self._waiters.append(waiter)
        try:
            if current is not None:
                self._offer(waiter, current)
            waiter.done.wait(timeout_s)
            return waiter.result
        finally:
            with self._lock:
                self._waiters.remove(waiter)

    def clear(self) -> None:
        """Forget the latest message (e.g. before a device resets its sequence numbers)."""
        with self._lock:
            self._latest = None
            self._latest_at_s = None

    def wait_first(self, timeout_s: float) -> M | None:
        """Block until any message has arrived; None on timeout."""
        return self.wait_for(lambda _m: True, timeout_s)

    def close(self) -> None:
        """Undeclare the subscriber and wake every waiter; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(zenoh.ZError):  # the session closed first: the subscriber went with it
            self._sub.undeclare()
        with self._lock:
            waiters = list(self._waiters)
        for waiter in waiters:
            waiter.done.set()

    def __enter__(self) -> TypedSubscriber[M]:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class TypedPublisher:
    """Publish encoded messages on one key; `express=True` skips batching (commands, e-stop).

    `reliable_delivery=True` makes a put wait for room in a full transmit queue instead of dropping the
    message (Zenoh's default): what a lockstep peer waits for (state, frame, truth, commands, e-stop)
    must never be dropped, or the loop stalls until the device re-publishes (0.2 s).
    """

    def __init__(self, session: zenoh.Session, key: str, *, express: bool = False,
                 priority: zenoh.Priority | None = None, reliable_delivery: bool = False) -> None:
        self.key = key
        self.published = 0
        congestion = zenoh.CongestionControl.BLOCK if reliable_delivery else zenoh.CongestionControl.DEFAULT
        self._pub = session.declare_publisher(key, express=express, priority=priority,
                                              congestion_control=congestion)
        self._closed = False

    def put(self, message: object, **encode_kw: Any) -> None:
        """Encode and publish; raises WireError for an invalid message, DeviceError after close."""
        payload = encode(message, **encode_kw)
        try:
            self._pub.put(payload)
        except zenoh.ZError as exc:
            raise DeviceError(f"publisher on {self.key!r}: put failed: {exc}") from exc
        self.published += 1

    @property
    def never_drops(self) -> bool:
        """Whether a put waits for room rather than drop the message (`reliable_delivery`)."""
        return bool(self._pub.congestion_control == zenoh.CongestionControl.BLOCK)

    def has_subscribers(self) -> bool:
        """Whether any subscriber matching this key is known to Zenoh right now."""
        status = self._pub.matching_status
        return bool(getattr(status, "matching", status))

    def wait_for_subscribers(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Block until a matching subscriber exists, `timeout_s` passes or `stop` is set; returns whether one
        does (a signal handler sets `stop`: a driver waiting for a viewer still stops at once)."""
        deadline = time.monotonic() + timeout_s
        while not self.has_subscribers():
            if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                return False
            time.sleep(0.01)
        return True

    def put_raw(self, payload: bytes | bytearray) -> None:
        """Publish bytes as they are: an already encoded payload (a `FramePayload`, replayed recordings) or,
        in tests, junk. Zenoh copies it before this returns, so the buffer may be reused at once."""
        try:
            self._pub.put(payload)
        except zenoh.ZError as exc:
            raise DeviceError(f"publisher on {self.key!r}: put failed: {exc}") from exc
        self.published += 1

    def close(self) -> None:
        """Undeclare the publisher; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(zenoh.ZError):  # the session closed first
            self._pub.undeclare()

    def __enter__(self) -> TypedPublisher:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def query(session: zenoh.Session, key: str, kind: type[M], timeout_s: float,
          request: object | None = None) -> M:
    """Ask the queryable on `key` and decode its first good reply as `kind`; blocks up to `timeout_s`.

    While nobody answers (a device still starting, its declaration not yet routed here) the query is
    repeated every 50 ms until `timeout_s` has passed.

    Args:
        request: an optional message sent with the query (encoded), e.g. a JsonMessage to sim_control.

    Raises:
        DeviceError: nobody answered in time, the server replied with an error, or the reply is malformed.
    """
    payload = encode(request) if request is not None else None
    deadline = time.monotonic() + timeout_s
    problems: list[str] = []
    while True:
        left = deadline - time.monotonic()
        try:
            for reply in session.get(key, timeout=max(left, 0.01), payload=payload):
                if reply.ok is None:
                    err = reply.err
                    problems.append(f"error reply: {err.payload.to_string() if err is not None else '?'}")
                    continue
                message = decode(reply.ok.payload.to_bytes(), kind)
                if isinstance(message, WireError):
                    problems.append(f"malformed reply: {message}")
                    continue
                return message
        except zenoh.ZError as exc:
            raise DeviceError(f"query {key!r}: Zenoh failed: {exc}") from exc
        if problems:
            raise DeviceError(f"query {key!r} for {kind.__name__}: no good reply: {'; '.join(problems)}")
        if deadline - time.monotonic() <= 0.05:
            raise DeviceError(f"query {key!r} for {kind.__name__}: nobody answered within {timeout_s:g} s "
                              f"(is the device running and connected?)")
        time.sleep(0.05)


def serve(session: zenoh.Session, key: str, reply: Callable[[], object]) -> zenoh.Queryable:
    """Answer every query on `key` with `encode(reply())`; the caller undeclares the queryable.

    `reply` runs on a Zenoh thread. If it raises, the querier gets an error reply naming the exception.
    """
    return _declare(session, key, lambda _query: reply())


def serve_requests(session: zenoh.Session, key: str, kind: type[R],
                   handler: Callable[[R], object]) -> zenoh.Queryable:
    """Answer queries that carry a `kind` request with `encode(handler(request))` (e.g. sim_control)."""

    def answer(query: zenoh.Query) -> object:
        if query.payload is None:
            raise WireError(f"{key}: expected a {kind.__name__} request payload, got none")
        request = decode(query.payload.to_bytes(), kind)
        if isinstance(request, WireError):
            raise request
        return handler(request)

    return _declare(session, key, answer)


def _declare(session: zenoh.Session, key: str, answer: Callable[[zenoh.Query], object]) -> zenoh.Queryable:
    warn = RateLimitedLog(_log)

    def on_query(query: zenoh.Query) -> None:
        try:
            _reply(query)
        finally:
            # The querier's get ends when the query is dropped. An exception's traceback holds this frame and
            # the query, so without this a refused request kept the querier waiting out its whole timeout.
            with contextlib.suppress(Exception):
                query.drop()

    def _reply(query: zenoh.Query) -> None:
        try:
            payload = encode(answer(query))
        except Exception as exc:  # reported to the querier instead
            warn.warning("queryable handler failed", key=key, error=repr(exc))
            with contextlib.suppress(zenoh.ZError):  # the querier is gone
                query.reply_err(f"{key}: {type(exc).__name__}: {exc}")
            return
        try:
            query.reply(key, payload)
        except zenoh.ZError as exc:
            warn.warning("queryable reply failed", key=key, error=str(exc))

    return session.declare_queryable(key, on_query)
