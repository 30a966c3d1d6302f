"""Bad puncture weights metadata: each bad field is refused by `load_weights` (and so by the detector) with
a `PunctureWeightsError` (a UsageError) naming the file, the field, what was expected and what it holds."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from rvc_bt.errors import UsageError
from rvc_bt.puncture.detector import PunctureDetector, PunctureWeightsError, default_weights_path, load_weights


def _config(**changes: Any) -> Callable[[dict[str, Any]], None]:
    return lambda blob: blob["config"].update(changes)


def _set(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda blob: blob.__setitem__(key, value)


def _drop_config_field(name: str) -> Callable[[dict[str, Any]], None]:
    return lambda blob: blob["config"].pop(name)


# (id, change to the shipped weights, words that must all appear after the file name)
BAD_FIELDS: list[tuple[str, Callable[[dict[str, Any]], None], list[str]]] = [
    ("summary_list", _set("summary", [1, 2]), ["'summary'", "expected a mapping", "got list [1, 2]"]),
    ("summary_str", _set("summary", "trained"), ["'summary'", "expected a mapping", "got str 'trained'"]),
    ("window_length_0", _config(window_length=0), ["config.window_length", "positive integer", "got 0"]),
    ("window_stride_neg", _config(window_stride=-4), ["config.window_stride", "positive integer", "got -4"]),
    ("crop_px_str", _config(crop_px="64"), ["config.crop_px", "multiple of 32", "got '64'"]),
    ("crop_px_not_32", _config(crop_px=48), ["config.crop_px", "multiple of 32", "got 48"]),
    ("hidden_float", _config(hidden=64.0), ["config.hidden", "positive integer", "got 64.0"]),
    ("hidden_bool", _config(hidden=True), ["config.hidden", "positive integer", "got True"]),
    ("widths_int", _config(widths=16), ["config.widths", "4 positive integers", "got 16"]),
    ("widths_three", _config(widths=(16, 32, 64)), ["config.widths", "4 positive integers", "got (16, 32, 64)"]),
    ("config_int", _set("config", 5), ["config: expected a mapping", "got 5"]),
    ("config_unknown", _config(depth=3), ["config: unknown field(s) 'depth'", "expected crop_px"]),
    ("config_missing_field", _drop_config_field("hidden"), ["config.hidden: missing", "positive integer"]),
    ("state_dict_list", _set("state_dict", []), ["'state_dict'", "expected a mapping", "got list"]),
]


def _write(tmp_path: Path, change: Callable[[dict[str, Any]], None]) -> Path:
    blob = torch.load(default_weights_path(), map_location="cpu", weights_only=True)
    change(blob)
    path = tmp_path / "weights.pt"
    torch.save(blob, path)
    return path


@pytest.mark.parametrize(("change", "words"), [case[1:] for case in BAD_FIELDS], ids=[c[0] for c in BAD_FIELDS])
def test_a_bad_field_is_refused_naming_file_field_expected_and_actual(
        tmp_path: Path, change: Callable[[dict[str, Any]], None], words: list[str]) -> None:
    path = _write(tmp_path, change)
    with pytest.raises(PunctureWeightsError) as e:
        load_weights(path)
    text = str(e.value)
    assert isinstance(e.value, UsageError)
    assert text.startswith(f"puncture weights {path}: "), text
    assert all(word in text for word in words), text


def test_the_detector_names_the_file_for_a_zero_window_length(tmp_path: Path) -> None:
    path = _write(tmp_path, _config(window_length=0))
    with pytest.raises(PunctureWeightsError) as e:
        PunctureDetector(path)
    assert str(path) in str(e.value) and "config.window_length" in str(e.value) and "got 0" in str(e.value)


def test_a_missing_summary_is_an_empty_one(tmp_path: Path) -> None:
    path = _write(tmp_path, lambda blob: blob.pop("summary"))
    _, summary = load_weights(path)
    assert summary == {}


def test_a_resaved_good_file_still_loads_with_its_config_and_summary(tmp_path: Path) -> None:
    shipped = torch.load(default_weights_path(), map_location="cpu", weights_only=True)
    model, summary = load_weights(_write(tmp_path, lambda blob: None))
    assert model.config.as_dict() == shipped["config"]
    assert summary == shipped["summary"] and not model.training


class _Gadget:
    """Something a weights file has no business holding: unpickling it would call our code."""


@pytest.mark.parametrize(("content", "words"), [
    (b"not a torch file at all", "the file is corrupt or not a torch file"),
    (None, "holds Python objects besides tensors and plain data"),
], ids=["garbage", "pickled-object"])
def test_an_unreadable_file_gets_one_line_without_torchs_unsafe_advice(tmp_path: Path, content: bytes | None,
                                                                       words: str) -> None:
    path = tmp_path / "weights.pt"
    if content is None:
        torch.save({"format": "x", "gadget": _Gadget()}, path)
    else:
        path.write_bytes(content)
    with pytest.raises(PunctureWeightsError) as info:
        load_weights(path)
    message = str(info.value)
    assert message.startswith(f"puncture weights {path}: cannot be read (") and words in message
    assert "weights_only" not in message and "file an issue" not in message.lower() and "\n" not in message


def test_a_corrupt_training_checkpoint_is_refused_naming_it(tmp_path: Path) -> None:
    from rvc_bt.datasets.puncture import PunctureDataset
    from rvc_bt.puncture.training import TrainConfig, train_model

    checkpoint = tmp_path / "w.ckpt"
    checkpoint.write_bytes(b"\x00garbage")
    frames = 24  # one clip of blank 64 px crops: the checkpoint is read before any training step
    data = PunctureDataset(crops=np.zeros((frames, 64, 64), np.uint8), labels=np.zeros(frames, np.uint8),
                           clip_start=np.array([0, frames], np.int64), puncture_frame=np.array([-1], np.int64),
                           kind=np.array([0], np.int64), eye_seed=np.array([1], np.int64), manifest={})
    with pytest.raises(UsageError, match=r"checkpoint .*w\.ckpt: cannot resume from it .*delete it"):
        train_model(data, TrainConfig(steps=1), checkpoint=checkpoint)
