"""Dataset generation from the simulator and the training loop (tiny sets, seconds)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rvc_bt.cli import main
from rvc_bt.datasets.puncture import generate_puncture_dataset, load_puncture_dataset
from rvc_bt.errors import UsageError
from rvc_bt.puncture.detector import load_weights
from rvc_bt.puncture.model import ModelConfig
from rvc_bt.puncture.training import TrainConfig, evaluate_model, train_and_save, train_model

TINY_MODEL = ModelConfig(widths=(8, 8, 16, 16), hidden=16)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("punct") / "data"
    generate_puncture_dataset(out, seed=3, clips=6)
    return out


def test_dataset_has_labelled_clips_of_every_kind_and_a_manifest(tiny_data: Path) -> None:
    manifest = json.loads((tiny_data / "manifest.json").read_text())
    data = load_puncture_dataset(tiny_data)
    assert manifest["seed"] == 3 and manifest["clips"] == 6 == data.clips
    assert manifest["counts"]["puncture"] >= 1 and manifest["counts"]["contact_only"] >= 1
    assert data.crops.dtype == np.uint8 and data.crops.shape[1:] == (64, 64)
    assert manifest["eye_seeds"] and min(manifest["eye_seeds"]) >= 1_000_000
    for i in range(data.clips):
        _, labels = data.clip(i)
        p = int(data.puncture_frame[i])
        if p >= 0:  # labels are 0 before the truth puncture frame and 1 from it on
            assert labels[:p].sum() == 0 and labels[p:].all()
        else:
            assert labels.sum() == 0


def test_dataset_is_deterministic_for_a_seed(tmp_path: Path) -> None:
    a = generate_puncture_dataset(tmp_path / "a", seed=11, clips=2)
    b = generate_puncture_dataset(tmp_path / "b", seed=11, clips=2)
    c = generate_puncture_dataset(tmp_path / "c", seed=12, clips=2)
    assert a["sha256"] == b["sha256"] != c["sha256"]
    assert not set(a["eye_seeds"]) & set(c["eye_seeds"])


def test_a_tampered_dataset_is_refused_naming_the_file(tiny_data: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "clips.npz").write_bytes((tiny_data / "clips.npz").read_bytes())
    manifest = json.loads((tiny_data / "manifest.json").read_text())
    manifest["sha256"] = "0" * 64
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UsageError) as e:
        load_puncture_dataset(bad)
    assert "clips.npz" in str(e.value) and "sha256" in str(e.value)
    with pytest.raises(UsageError) as e:
        load_puncture_dataset(tmp_path / "nowhere")
    assert "manifest.json" in str(e.value)


def test_training_lowers_the_loss_within_seconds(tiny_data: Path) -> None:
    data = load_puncture_dataset(tiny_data)
    config = TrainConfig(steps=40, batch_clips=4, chunk_windows=4, warmup_steps=5, lr=3e-3, threads=1,
                         model=TINY_MODEL)
    result = train_model(data, config)
    assert result.steps_done == 40 and len(result.losses) == 40
    first, last = np.mean(result.losses[:8]), np.mean(result.losses[-8:])
    assert last < 0.8 * first, f"loss {first:.3f} → {last:.3f}"
    assert np.mean(result.bce[-8:]) < np.mean(result.bce[:8])


def test_training_is_deterministic_for_a_seed_and_aux_weight_zero_skips_the_decoder(tiny_data: Path) -> None:
    data = load_puncture_dataset(tiny_data)
    config = TrainConfig(steps=3, batch_clips=2, chunk_windows=2, warmup_steps=1, threads=1, model=TINY_MODEL)
    a, b = train_model(data, config), train_model(data, config)
    assert a.losses == b.losses
    plain = train_model(data, TrainConfig(**{**config.__dict__, "aux_weight": 0.0}))
    assert plain.losses == plain.bce  # loss is the BCE alone
    assert a.losses != a.bce


def test_train_and_save_writes_loadable_weights_a_checkpoint_and_validation_metrics(tiny_data: Path,
                                                                                    tmp_path: Path) -> None:
    data = load_puncture_dataset(tiny_data)
    out = tmp_path / "w.pt"
    config = TrainConfig(steps=4, batch_clips=2, chunk_windows=2, warmup_steps=1, threads=1, checkpoint_every=2,
                         model=TINY_MODEL)
    summary = train_and_save(data, out, config, validation=data)
    assert (tmp_path / "w.ckpt").is_file()
    model, stored = load_weights(out)
    assert stored["data"]["sha256"] == data.manifest["sha256"]
    assert stored["validation"]["clips"] == data.clips == summary["validation"]["clips"]
    assert model.config == TINY_MODEL
    blob = torch.load(out, weights_only=True)
    assert blob["state_dict"] and not any(k.startswith("decoder.") for k in blob["state_dict"])  # inference only
    metrics = evaluate_model(model, data)
    assert 0.0 <= metrics["frame_accuracy"] <= 1.0 and metrics["frames"] == data.crops.shape[0]


def test_cli_dataset_and_train_round_trip(tmp_path: Path) -> None:
    data = tmp_path / "d"
    assert main(["dataset", "puncture", "--out", str(data), "--seed", "4", "--clips", "2", "--no-progress"]) == 0
    out = tmp_path / "m.pt"
    assert main(["train", "puncture", "--data", str(data), "--out", str(out), "--steps", "2", "--threads", "1",
                 "--no-progress", "--json", str(tmp_path / "s.json")]) == 0
    assert out.is_file() and json.loads((tmp_path / "s.json").read_text())["steps_done"] == 2
    assert main(["train", "puncture", "--data", str(data), "--out", str(tmp_path / "m.bin")]) == 2
    assert main(["dataset", "puncture", "--out", str(data), "--clips", "0"]) == 2
