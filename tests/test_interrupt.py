"""A signal's stop request survives code that swallows its KeyboardInterrupt (rvc_bt/executive/interrupt.py)."""

from __future__ import annotations

import contextlib
import os
import signal

import pytest

from rvc_bt.executive import interrupt


def test_a_swallowed_interrupt_is_still_taken_once() -> None:
    previous = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    try:
        interrupt.install()
        with contextlib.suppress(KeyboardInterrupt):  # what a finalizer run by the garbage collector does
            os.kill(os.getpid(), signal.SIGTERM)
        assert interrupt.take() is True
        assert interrupt.take() is False  # taken: only a second signal makes a second request
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        assert interrupt.take() is True
    finally:
        signal.signal(signal.SIGTERM, previous[0])
        signal.signal(signal.SIGINT, previous[1])
        interrupt.take()
