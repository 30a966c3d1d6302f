"""OpenCV runs on one thread in rvc-bt's processes (its pool spins between small calls), unless the user
set OPENCV_FOR_THREADS_NUM; children inherit the choice."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import cv2
import pytest

from rvc_bt.cli import main
from rvc_bt.opencv_threads import OPENCV_THREADS_ENV, limit_opencv_threads

PROBE = ("from rvc_bt.opencv_threads import limit_opencv_threads\n"
         "{before}limit_opencv_threads()\n"
         "import cv2, os, subprocess, sys\n"
         "child = subprocess.run([sys.executable, '-c', 'import cv2; print(cv2.getNumThreads())'],\n"
         "                       capture_output=True, text=True, check=True).stdout.strip()\n"
         "print(cv2.getNumThreads(), child)\n")


def _probe(env_value: str | None, import_first: bool = False) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != OPENCV_THREADS_ENV}
    if env_value is not None:
        env[OPENCV_THREADS_ENV] = env_value
    code = PROBE.format(before="import cv2\n" if import_first else "")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return out.stdout.split()


def test_one_thread_here_and_in_children() -> None:
    assert _probe(None) == ["1", "1"]


def test_opencv_loaded_before_is_resized_too() -> None:
    assert _probe(None, import_first=True) == ["1", "1"]


def test_a_users_choice_is_kept() -> None:
    assert _probe("2") == ["2", "2"]


@pytest.fixture
def restore_opencv_threads(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.delenv(OPENCV_THREADS_ENV, raising=False)
    before = cv2.getNumThreads()
    yield
    cv2.setNumThreads(before)


@pytest.mark.usefixtures("restore_opencv_threads")
def test_the_cli_limits_it_before_any_command() -> None:
    cv2.setNumThreads(2)
    assert main(["validate", "trees/cannulation.yaml"]) == 0
    assert os.environ[OPENCV_THREADS_ENV] == "1" and cv2.getNumThreads() == 1


@pytest.mark.usefixtures("restore_opencv_threads")
def test_a_users_setting_is_left_alone_in_process(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(OPENCV_THREADS_ENV, "2")
    cv2.setNumThreads(2)
    limit_opencv_threads()
    assert cv2.getNumThreads() == 2 and os.environ[OPENCV_THREADS_ENV] == "2"
