"""The puncture network's parts: ResNet-18 topology, window sampling, crops, feature caching, decoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rvc_bt.errors import UsageError
from rvc_bt.puncture.model import ModelConfig, PunctureNet
from rvc_bt.puncture.resnet import ORIGINAL_WIDTHS, ResNet18
from rvc_bt.puncture.windows import WindowBuffer, WindowSpec, crop_gray


@pytest.mark.parametrize("widths", [ORIGINAL_WIDTHS, (16, 32, 64, 128)], ids=["original", "reduced"])
def test_resnet18_has_the_18_layer_topology(widths: tuple[int, int, int, int]) -> None:
    net = ResNet18(in_channels=1, widths=widths)
    assert net.conv_layer_count() == 17  # + the classifier of the head = 18 weighted layers
    blocks = [m for m in net.modules() if m.__class__.__name__ == "BasicBlock"]
    assert len(blocks) == 8
    out = net(torch.zeros(2, 1, 64, 64))
    assert out.shape == (2, widths[-1], 2, 2)


def test_resnet18_original_width_parameter_count_matches_the_paper_backbone() -> None:
    # torchvision's resnet18 has 11,176,512 parameters without its fc layer (3-channel stem).
    net = ResNet18(in_channels=3, widths=ORIGINAL_WIDTHS)
    assert sum(p.numel() for p in net.parameters()) == 11_176_512


def test_resnet18_rejects_bad_widths() -> None:
    with pytest.raises(UsageError) as e:
        ResNet18(widths=(16, 32, 64))  # type: ignore[arg-type]
    assert "widths" in str(e.value)


def test_window_spec_is_the_7hz_stride_with_a_padded_start() -> None:
    spec = WindowSpec(length=5, stride=4)
    assert spec.rate_hz == pytest.approx(7.5)
    assert spec.indices(20).tolist() == [4, 8, 12, 16, 20]
    assert spec.indices(5).tolist() == [0, 0, 0, 1, 5]
    assert spec.indices(0).tolist() == [0, 0, 0, 0, 0]
    with pytest.raises(UsageError):
        WindowSpec(length=0)


def test_window_buffer_yields_a_window_on_every_frame_matching_the_spec() -> None:
    spec = WindowSpec(length=4, stride=3)
    buf = WindowBuffer(spec)
    for t in range(25):
        window = buf.push(t)
        assert window == spec.indices(t).tolist(), f"frame {t}"
    buf.reset()
    assert buf.push(99) == [99, 99, 99, 99]


def test_crop_is_centred_on_the_sub_pixel_tip_and_replicates_borders() -> None:
    image = np.zeros((100, 120, 3), np.uint8)
    image[40, 70] = (255, 255, 255)
    crop = crop_gray(image, (70.0, 40.0), 32)
    assert crop.shape == (32, 32) and crop.dtype == np.uint8
    w = crop.astype(float)
    vs, us = np.mgrid[0:32, 0:32]
    # the centre pixel lands at crop coordinate (size - 1) / 2, split bilinearly over its four neighbours
    assert float((w * us).sum() / w.sum()) == pytest.approx(15.5)
    assert float((w * vs).sum() / w.sum()) == pytest.approx(15.5)
    edge = crop_gray(np.full((50, 50), 77, np.uint8), (0.0, 0.0), 32)
    assert int(edge.min()) == 77 and int(edge.max()) == 77
    with pytest.raises(UsageError):
        crop_gray(image, (float("nan"), 1.0), 32)


def test_cached_frame_features_give_the_same_logits_as_the_whole_window() -> None:
    torch.manual_seed(0)
    net = PunctureNet(ModelConfig(widths=(8, 8, 16, 16), hidden=16)).eval()
    window = torch.rand(3, 5, 64, 64) * 255
    with torch.no_grad():
        logits, recon = net(window)
        feats = net.frame_features(window.reshape(15, 64, 64)).reshape(3, 5, -1)
        cached = net.head(feats)
    assert recon is None
    assert torch.allclose(logits, cached, atol=1e-5)


def test_decoder_reconstructs_every_input_crop_only_when_asked() -> None:
    net = PunctureNet(ModelConfig(widths=(8, 8, 16, 16), hidden=16))
    logits, recon = net(torch.rand(2, 5, 64, 64) * 255, decode=True)
    assert logits.shape == (2,)
    assert recon is not None and recon.shape == (2, 5, 64, 64)


def test_network_rejects_a_wrong_crop_size_naming_the_expected_shape() -> None:
    net = PunctureNet(ModelConfig(widths=(8, 8, 16, 16), hidden=16))
    with pytest.raises(UsageError) as e:
        net(torch.zeros(1, 5, 48, 48))
    assert "64" in str(e.value) and "48" in str(e.value)
