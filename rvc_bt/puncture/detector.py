"""Puncture detection at run time: the shipped weights, p(puncture) every frame, confirmation over frames.

`PunctureDetector.update(image, tip_px)` crops around the TRACKED tip, runs the backbone once on the new
crop (features of earlier frames are cached), the GRU over the newest 7 Hz-stride window, and applies the
`ConfirmationRule`: puncture is declared once p ≥ threshold on `confirm_frames` consecutive frames.
`load_weights` refuses a missing, unreadable or foreign file, or one whose config, state dict or summary is
malformed, with a `PunctureWeightsError` naming the file (and the field, expected against actual).
The decoder is not part of the weights: inference never runs it.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from rvc_bt.errors import RvcError, UsageError, WeightsError, short_repr
from rvc_bt.puncture.model import ModelConfig, PunctureNet
from rvc_bt.puncture.windows import WindowBuffer, WindowSpec, crop_gray
from rvc_bt.summary_file import strict_json

WEIGHTS_FORMAT = "rvc-bt-puncture"
WEIGHTS_VERSION = 1


class PunctureWeightsError(WeightsError):
    """A puncture weights file that is missing, unreadable, or not rvc-bt puncture weights (exit code 2)."""


def default_weights_path() -> Path:
    """The weights shipped in the package (rvc_bt/weights/puncture.pt)."""
    return Path(str(resources.files("rvc_bt") / "weights" / "puncture.pt"))


class WeightsWriteError(RvcError, OSError):
    """Weights that could not be written; the file keeps what it held, the summary went to stderr (exit 1)."""


def save_weights(model: PunctureNet, path: Path, summary: dict[str, Any]) -> None:
    """Write inference weights (no decoder) with the model config and the training summary, whole or not at
    all: into a temporary file beside `path`, then renamed over it.

    Raises:
        WeightsWriteError: naming `path` and the reason, after printing the summary to stderr; `path` is as
            it was (a disk-full or quota failure no longer destroys the previous weights).
    """
    state = {k: v for k, v in model.state_dict().items() if not k.startswith("decoder.")}
    blob = {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "config": model.config.as_dict(),
            "state_dict": state, "summary": summary}
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(blob, tmp)
        tmp.replace(path)
    except (OSError, RuntimeError) as exc:  # torch reports a failed write as RuntimeError ("enforce fail")
        with contextlib.suppress(OSError):
            tmp.unlink()
        sys.stderr.write(json.dumps(strict_json(summary), indent=2) + "\n")
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).strip().splitlines()[0]
        why = why if len(why) <= 120 else why[:117] + "..."
        raise WeightsWriteError(f"puncture weights {path}: could not be written ({why}); it keeps "
                                f"what it held, and the training summary is printed above on stderr") from None


def torch_load_problem(exc: Exception) -> str:
    """What went wrong in a `torch.load(..., weights_only=True)`, in one line and without torch's advice to
    load the file unsafely (weights_only=False runs whatever code a pickle holds) or to file an issue."""
    text = str(exc)
    if "Unsupported global" in text:
        return ("it holds Python objects besides tensors and plain data, which rvc-bt refuses to load: "
                "unpickling them could run code")
    if "Weights only load failed" in text:  # the unpickler's own reason follows torch's advice
        tail = text.split("WeightsUnpickler error:", 1)[-1] if "WeightsUnpickler error:" in text else ""
        lines = [line.strip() for line in tail.splitlines() if line.strip()]
        text = lines[0] if lines else "unreadable pickle"
    first = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
    if "PytorchStreamReader" in first or "central directory" in first or "miniz" in first:
        return f"{type(exc).__name__}: the file is truncated, or not a torch file"
    first = first.split(". ")[0]  # the first sentence: torch's further advice is not about this file
    first = first if len(first) <= 160 else first[:157] + "..."
    return f"{type(exc).__name__}: {first}; the file is corrupt or not a torch file"


def load_weights(path: Path | None = None) -> tuple[PunctureNet, dict[str, Any]]:
    """Load (model in eval mode, training summary) from `path` (default: the shipped weights).

    Raises:
        PunctureWeightsError: the file is missing, does not load, is not puncture weights, or its tensors do
            not fit the network it describes.
    """
    path = Path(path) if path is not None else default_weights_path()
    if path.is_dir():
        raise PunctureWeightsError(f"puncture weights {path}: is a folder, not a weights file (.pt)")
    if not path.is_file():
        raise PunctureWeightsError(f"puncture weights {path}: file not found (train them with "
                                   f"`rvc-bt train puncture --data DIR --out {path}`)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises pickle/zip/runtime errors of several kinds on a bad file
        raise PunctureWeightsError(f"puncture weights {path}: cannot be read ({torch_load_problem(exc)})") from exc
    if isinstance(blob, dict) and "optimizer" in blob and "step" in blob and "format" not in blob:
        raise PunctureWeightsError(f"puncture weights {path}: this is a training checkpoint (step "
                                   f"{blob.get('step')!r}), not weights: pass the .pt file that "
                                   f"`rvc-bt train puncture --out` wrote")
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        found = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise PunctureWeightsError(f"puncture weights {path}: expected format {WEIGHTS_FORMAT!r}, got {found!r}")
    if blob.get("version") != WEIGHTS_VERSION:
        raise PunctureWeightsError(f"puncture weights {path}: expected version {WEIGHTS_VERSION}, "
                                   f"got {blob.get('version')!r}")
    config, state, summary = _checked_fields(blob, path)
    try:
        model = PunctureNet(config)
        missing, unexpected = model.load_state_dict(state, strict=False)
    except (KeyError, TypeError, RuntimeError, UsageError) as exc:
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        shown = "; ".join(lines[1:3] if len(lines) > 1 else lines[:1])
        more = f" (and {len(lines) - 3} more)" if len(lines) > 3 else ""
        raise PunctureWeightsError(f"puncture weights {path}: its tensors do not fit the network its config "
                                   f"describes: {short_repr(shown, 240)}{more}") from exc
    missing = [k for k in missing if not k.startswith("decoder.")]
    if missing or unexpected:
        raise PunctureWeightsError(f"puncture weights {path}: missing tensors {missing[:5]}, "
                                   f"unexpected {list(unexpected)[:5]}")
    model.eval()
    return model, summary


def _checked_fields(blob: dict[str, Any], path: Path) -> tuple[ModelConfig, dict[str, Any], dict[str, Any]]:
    """The config, state dict and summary of a loaded weights file, each checked before anything uses it
    (a bad window length would otherwise surface later, from the detector, without the file's name).

    Raises:
        PunctureWeightsError: naming `path`, the field, what was expected and what the file holds.
    """
    if "config" not in blob:
        raise PunctureWeightsError(f"puncture weights {path}: field 'config' is missing "
                                   "(expected the network's shape: crop_px, widths, ...)")
    try:
        config = ModelConfig.from_dict(blob["config"])
    except UsageError as exc:
        raise PunctureWeightsError(f"puncture weights {path}: field {exc}") from exc
    state = blob.get("state_dict")
    if not isinstance(state, dict):
        raise PunctureWeightsError(f"puncture weights {path}: field 'state_dict': expected a mapping of "
                                   f"tensor names to tensors, got {type(state).__name__}")
    summary = blob.get("summary", {})
    if not isinstance(summary, dict):
        raise PunctureWeightsError(f"puncture weights {path}: field 'summary': expected a mapping (the "
                                   f"training record), got {type(summary).__name__} {short_repr(summary)}")
    return config, state, dict(summary)


@dataclass(frozen=True)
class ConfirmationRule:
    """Declare puncture when p ≥ `threshold` on `confirm_frames` consecutive camera frames, or at once when
    one frame reaches `certain` (None: never).

    Defaults chosen on the held-out clips (MODEL_CARD.md): 0.9 × 2 frames halves the false alarms of
    0.5 × 2 for one more miss in 85 and the same median delay. A strong wall's pop reads p ≈ 1.0 in its
    first frame, but the tip may then rest on the vein's lower wall (the needle bows again) and p flickers
    below 0.9 while the insertion pushes on towards a double puncture; one frame at ≥ 0.99 gave no false
    alarm on 360 held-out clips.
    """

    threshold: float = 0.9
    confirm_frames: int = 2
    certain: float | None = 0.99

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise UsageError(f"ConfirmationRule.threshold must be in (0, 1), got {self.threshold}")
        if self.confirm_frames < 1:
            raise UsageError(f"ConfirmationRule.confirm_frames must be >= 1, got {self.confirm_frames}")
        if self.certain is not None and not self.threshold <= self.certain < 1.0:
            raise UsageError(f"ConfirmationRule.certain must be in [threshold, 1) or None, got {self.certain}")

    def confirms(self, p: float, run: int) -> bool:
        """Whether a frame of probability `p`, the `run`-th in a row at or above the threshold, confirms."""
        return run >= self.confirm_frames or (self.certain is not None and p >= self.certain)

    def first_detection(self, probabilities: NDArray[np.float64]) -> int | None:
        """Index of the frame at which a sequence of p values first confirms a puncture, or None."""
        run = 0
        for i, p in enumerate(probabilities):
            run = run + 1 if p >= self.threshold else 0
            if self.confirms(float(p), run):
                return i
        return None


@dataclass(frozen=True)
class PunctureReading:
    """One frame's output: p(puncture), whether puncture is (now or already) confirmed, and the cost."""

    frame_index: int
    probability: float
    detected: bool
    consecutive: int
    inference_ms: float


class PunctureDetector:
    """Frame-by-frame puncture detector; one instance per insertion (call `reset` before the next)."""

    def __init__(self, weights: Path | None = None, rule: ConfirmationRule | None = None,
                 threads: int | None = 1) -> None:
        """Load the weights and warm the network up. One intra-op thread by default: with two on a
        2-core machine, an inference now and then waited for a descheduled worker (3 → 10–17 ms: frame →
        command up to 43 ms); one thread takes 3–5 ms every time (`rvc-bt bench latency`)."""
        self.model, self.summary = load_weights(weights)
        self.rule = rule or ConfirmationRule()
        c = self.model.config
        self.crop_px = c.crop_px
        self._buffer = WindowBuffer(WindowSpec(c.window_length, c.window_stride))
        if threads is not None:
            torch.set_num_threads(threads)
        with torch.no_grad():  # the first pass allocates and picks kernels (~1 s): not on the first real frame
            self.model.head(self.model.frame_features(torch.zeros(1, c.crop_px, c.crop_px))[None])
        self.reset()

    def reset(self) -> None:
        """Start a new insertion: forget frames, probabilities and any confirmed detection."""
        self._buffer.reset()
        self._consecutive = 0
        self.detected = False
        self.detected_frame: int | None = None
        self.probability = 0.0

    @torch.no_grad()
    def update(self, image: NDArray[np.uint8], tip_px: tuple[float, float]) -> PunctureReading:
        """Feed one camera frame (BGR or gray) and the tracked tip pixel (u, v); blocks ~ms (CPU)."""
        return self.update_crop(crop_gray(image, tip_px, self.crop_px))

    @torch.no_grad()
    def update_crop(self, crop: NDArray[np.uint8]) -> PunctureReading:
        """Feed one ready (crop_px, crop_px) grayscale crop around the tip."""
        if crop.shape != (self.crop_px, self.crop_px):
            raise UsageError(f"PunctureDetector: crop must be ({self.crop_px}, {self.crop_px}), got {crop.shape}")
        started = time.perf_counter()
        feature = self.model.frame_features(torch.from_numpy(np.ascontiguousarray(crop))[None])[0]
        window = torch.stack(self._buffer.push(feature))[None]  # type: ignore[arg-type]
        p = float(torch.sigmoid(self.model.head(window))[0])
        self.probability = p
        self._consecutive = self._consecutive + 1 if p >= self.rule.threshold else 0
        index = self._buffer.frames_seen - 1
        if not self.detected and self.rule.confirms(p, self._consecutive):
            self.detected, self.detected_frame = True, index
        return PunctureReading(frame_index=index, probability=p, detected=self.detected,
                               consecutive=self._consecutive,
                               inference_ms=(time.perf_counter() - started) * 1e3)
