"""Retraining safely: a checkpoint resumes only its own training, every stop keeps a checkpoint, a failed
weights write keeps the old file, and the messages name what is wrong (tiny sets, seconds)."""

from __future__ import annotations

import dataclasses
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from rvc_bt.datasets.puncture import PunctureDataset, generate_puncture_dataset, load_puncture_dataset
from rvc_bt.errors import UsageError
from rvc_bt.puncture import detector as detector_module
from rvc_bt.puncture import training
from rvc_bt.puncture.detector import PunctureWeightsError, WeightsWriteError, load_weights
from rvc_bt.puncture.model import ModelConfig
from rvc_bt.puncture.training import TrainConfig, train_and_save, train_model

TINY = ModelConfig(widths=(8, 8, 16, 16), hidden=16)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> PunctureDataset:
    out = tmp_path_factory.mktemp("resume") / "data"
    generate_puncture_dataset(out, seed=5, clips=4)
    return load_puncture_dataset(out)


def _config(**changes: Any) -> TrainConfig:
    base = {"steps": 8, "batch_clips": 2, "chunk_windows": 2, "warmup_steps": 1, "threads": 1,
            "checkpoint_every": 4, "model": TINY}
    return TrainConfig(**{**base, **changes})


def test_a_checkpoint_of_other_settings_is_not_resumed(data: PunctureDataset, tmp_path: Path) -> None:
    ckpt = tmp_path / "w.ckpt"
    train_model(data, _config(steps=4), checkpoint=ckpt)
    with pytest.raises(UsageError) as info:
        train_model(data, _config(steps=4, seed=7, aux_weight=0.0), checkpoint=ckpt)
    text = str(info.value)
    assert "cannot resume from it: it was trained with other settings" in text
    assert "seed: 0 there, 7 now" in text and "aux_weight: 1.0 there, 0.0 now" in text
    assert "delete it to train from the start" in text


def test_a_complete_training_is_not_run_again(data: PunctureDataset, tmp_path: Path) -> None:
    ckpt = tmp_path / "w.ckpt"
    train_model(data, _config(steps=4), checkpoint=ckpt)
    with pytest.raises(UsageError, match="is at step 4 of 4: this training is complete"):
        train_model(data, _config(steps=4), checkpoint=ckpt)


class _Clock:
    """A monotonic clock that moves one second per reading (the time limit comes after a few steps)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 1.0
        return self.now


def test_the_time_limit_writes_a_checkpoint_that_resumes_exactly(data: PunctureDataset, tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    whole = train_model(data, _config())
    ckpt = tmp_path / "w.ckpt"
    with monkeypatch.context() as patch:
        patch.setattr(training.time, "monotonic", _Clock())
        first = train_model(data, _config(max_minutes=5.5 / 60.0), checkpoint=ckpt)  # stops after 5 steps
    assert first.stopped_early and first.steps_done == 5  # not a multiple of checkpoint_every
    assert int(torch.load(ckpt, weights_only=True)["step"]) == 5
    rest = train_model(data, _config(), checkpoint=ckpt)
    assert rest.resumed_from_step == 5 and rest.steps_done == 8
    assert first.losses + rest.losses == whole.losses  # bit-exact against the uninterrupted run


def test_a_training_stopped_at_the_time_limit_does_not_replace_the_weights(
        data: PunctureDataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # it wrote 1 step of 50 over --out and reported success (review, session 17)
    out = tmp_path / "w.pt"
    out.write_bytes(b"the shipped weights")
    with monkeypatch.context() as patch:
        patch.setattr(training.time, "monotonic", _Clock())
        summary = train_and_save(data, out, _config(max_minutes=5.5 / 60.0))
    assert summary["stopped_early"] and not summary["weights_written"] and summary["steps_done"] == 5
    assert out.read_bytes() == b"the shipped weights"
    assert int(torch.load(tmp_path / "w.ckpt", weights_only=True)["step"]) == 5  # the rerun resumes from it


def test_ctrl_c_finishes_the_step_writes_a_checkpoint_and_stops(data: PunctureDataset, tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    lr = training._lr

    def interrupting(step: int, config: TrainConfig) -> float:
        if step == 2:
            os.kill(os.getpid(), signal.SIGINT)  # arrives in the middle of step 2
        return lr(step, config)

    monkeypatch.setattr(training, "_lr", interrupting)
    ckpt = tmp_path / "w.ckpt"
    with pytest.raises(KeyboardInterrupt):
        train_model(data, _config(), checkpoint=ckpt)
    assert int(torch.load(ckpt, weights_only=True)["step"]) == 3  # step 2 finished, then the stop


def test_a_failed_weights_write_keeps_the_old_file_and_prints_the_summary(
        data: PunctureDataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "w.pt"
    train_and_save(data, out, _config(steps=2))
    before = out.read_bytes()
    (tmp_path / "w.ckpt").unlink(missing_ok=True)
    real_save = torch.save

    def disk_full(obj: object, path: Any) -> None:
        Path(path).write_bytes(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(detector_module.torch, "save", disk_full)
    with pytest.raises(WeightsWriteError) as info:
        train_and_save(data, out, _config(steps=2, seed=3))
    monkeypatch.setattr(detector_module.torch, "save", real_save)
    assert "could not be written (No space left on device)" in str(info.value) and str(out) in str(info.value)
    assert out.read_bytes() == before  # the previous weights, whole
    assert not list(tmp_path.glob(".w.pt.tmp"))
    assert '"steps_done": 2' in capsys.readouterr().err


def test_validation_crops_of_another_size_are_refused_before_training(data: PunctureDataset, tmp_path: Path) -> None:
    small = dataclasses.replace(data, crops=np.ascontiguousarray(data.crops[:, :32, :32]))
    with pytest.raises(UsageError, match=r"--val crops are 32 px, the model expects 64 px"):
        train_and_save(data, tmp_path / "w.pt", _config(steps=2), validation=small)
    assert not (tmp_path / "w.ckpt").exists()  # nothing trained


def test_weights_messages_name_a_checkpoint_and_a_folder(data: PunctureDataset, tmp_path: Path) -> None:
    ckpt = tmp_path / "w.ckpt"
    train_model(data, _config(steps=4), checkpoint=ckpt)
    with pytest.raises(PunctureWeightsError, match=r"this is a training checkpoint \(step 4\), not weights"):
        load_weights(ckpt)
    with pytest.raises(PunctureWeightsError, match="is a folder, not a weights file"):
        load_weights(tmp_path)
