"""Seeded training of the puncture network on generated clips, with a progress bar and checkpoints.

One step samples `batch_clips` clips and, from each, a chunk of consecutive frames long enough for
`chunk_windows` overlapping windows (most chunks straddle the puncture frame of a punctured clip, where
the decision matters). The backbone runs once per chunk frame; the GRU runs on every window of the chunk.
Loss = BCE(p, y) + aux_weight · MSE(decoder(features), normalized crop) (paper eq. 3; aux_weight = 0
trains without the decoder, for the ablation). Deterministic for (seed, data) on one thread count.
Evaluation (`evaluate_model`) replays every clip frame by frame exactly as the detector does.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from rvc_bt.datasets.puncture import PunctureDataset
from rvc_bt.errors import UsageError, short_repr
from rvc_bt.log import get_logger
from rvc_bt.puncture.detector import ConfirmationRule, save_weights, torch_load_problem
from rvc_bt.puncture.model import ModelConfig, PunctureNet, normalize_crops
from rvc_bt.puncture.windows import WindowSpec

_log = get_logger("rvc_bt.puncture.training")


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (all recorded in the weights file and the model card)."""

    steps: int = 1200
    batch_clips: int = 8
    chunk_windows: int = 12
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    aux_weight: float = 1.0
    aux_frames: int = 4  # decoder target frames per chunk (a subset keeps the decoder cheap)
    transition_fraction: float = 0.6  # chunks of punctured clips that straddle the puncture frame
    seed: int = 0
    threads: int = 2
    checkpoint_every: int = 100
    max_minutes: float = 28.0
    model: ModelConfig = field(default_factory=ModelConfig)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


@dataclass
class TrainResult:
    """What a run produced: loss history (per step of this run), wall time, steps done (in all, counting a
    resumed checkpoint's), the step it resumed from, the trained model."""

    losses: list[float]
    bce: list[float]
    wall_s: float
    steps_done: int
    stopped_early: bool
    model: PunctureNet
    resumed_from_step: int = 0


# Settings that do not change what a step computes: a checkpoint resumes under other values of these.
_FREE_SETTINGS = ("threads", "max_minutes", "checkpoint_every")


def training_identity(data: PunctureDataset, config: TrainConfig) -> dict[str, Any]:
    """What a checkpoint must have been trained with to be resumed: the data (its SHA-256 and size) and every
    setting that changes a step (seed, steps, aux weight, the network's shape, ...)."""
    settings = {k: v for k, v in config.as_dict().items() if k not in _FREE_SETTINGS}
    return {"data_sha256": data.manifest.get("sha256"), "data_clips": int(data.clips), **settings}


def _identity_problem(found: Any, expected: dict[str, Any]) -> str | None:
    """Why a checkpoint's recorded identity differs from this training's (None when it matches)."""
    if not isinstance(found, dict):
        return "it records no training settings (written by an older rvc-bt)"
    changed = [k for k in expected if found.get(k) != expected[k]] + [k for k in found if k not in expected]
    if not changed:
        return None
    shown = "; ".join(f"{k}: {short_repr(found.get(k), 40)} there, {short_repr(expected.get(k), 40)} now"
                      for k in changed[:4])
    return f"it was trained with other settings ({shown}{'; ...' if len(changed) > 4 else ''})"


class _StopRequest:
    """Ctrl-C while training: the step in progress finishes, a checkpoint is written, then the run stops
    (a second Ctrl-C stops at once). Only the main thread can take the signal; elsewhere this does nothing."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def _on_sigint(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def _chunk(rng: np.random.Generator, data: PunctureDataset, clip: int, spec: WindowSpec, windows: int,
           transition_fraction: float) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
    """Global frame indices (span + windows) of one chunk and the labels of its `windows` window ends."""
    a, b = int(data.clip_start[clip]), int(data.clip_start[clip + 1])
    n = b - a
    span = spec.span_frames
    p = int(data.puncture_frame[clip])
    if p >= 0 and rng.random() < transition_fraction:
        start = p - span - int(rng.integers(0, windows))
    else:
        start = int(rng.integers(-span, max(n - span - windows, -span) + 1))
    local = np.clip(start + np.arange(span + windows), 0, n - 1)
    ends = np.clip(start + span + np.arange(windows), 0, n - 1)
    return a + local, data.labels[a + ends].astype(np.float32)


def _lr(step: int, config: TrainConfig) -> float:
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(config.steps - config.warmup_steps, 1)
    return config.lr * 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


def train_model(data: PunctureDataset, config: TrainConfig, checkpoint: Path | None = None,
                progress: bool = False) -> TrainResult:
    """Train a fresh PunctureNet on `data` (blocks; CPU). Saves a resumable checkpoint every N steps.

    Raises:
        UsageError: the dataset's crop size differs from the model's, or it has no clips.
    """
    if data.clips < 1:
        raise UsageError("train puncture: the dataset has no clips")
    if data.crops.shape[1] != config.model.crop_px:
        raise UsageError(f"train puncture: dataset crops are {data.crops.shape[1]} px, the model expects "
                         f"{config.model.crop_px} px")
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = PunctureNet(config.model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    start_step = 0
    identity = training_identity(data, config)
    if checkpoint is not None and checkpoint.is_file():
        try:  # plain data and tensors only: a checkpoint never needs to run code to load
            state = torch.load(checkpoint, weights_only=True)
        except Exception as exc:  # torch and pickle raise many kinds on a bad or foreign file
            raise UsageError(f"train puncture: checkpoint {checkpoint}: cannot resume from it "
                             f"({torch_load_problem(exc)}); delete it to train from the start") from exc
        mismatch = _identity_problem(state.get("identity") if isinstance(state, dict) else None, identity)
        if mismatch is not None:
            raise UsageError(f"train puncture: checkpoint {checkpoint}: cannot resume from it: {mismatch}; delete "
                             f"it to train from the start, or train into another --out")
        try:
            model.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            rng.bit_generator.state = state["rng"]
            torch.set_rng_state(state["torch_rng"])
            start_step = int(state["step"])
        except Exception as exc:  # its tensors or states do not fit (KeyError, RuntimeError, ...)
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise UsageError(f"train puncture: checkpoint {checkpoint}: cannot resume from it ({type(exc).__name__}: "
                             f"{short_repr(first, 120)}; not a checkpoint of this training); delete it to train "
                             f"from the start") from exc
        if start_step >= config.steps:
            raise UsageError(f"train puncture: checkpoint {checkpoint} is at step {start_step} of {config.steps}: "
                             f"this training is complete (its weights are the --out file it wrote); delete the "
                             f"checkpoint to train again")
        _log.info("resumed from checkpoint", checkpoint=str(checkpoint), step=start_step)
    losses: list[float] = []
    bces: list[float] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.steps, initial=start_step, unit="step", desc="train puncture")
    started = time.monotonic()
    stopped_early = False
    model.train()
    with _StopRequest() as stop:
        step = _steps(data, config, model, optimizer, rng, start_step, checkpoint, identity, stop, bar,
                      losses, bces, started)
    if step < config.steps:
        stopped_early = True
    if bar is not None:
        bar.close()
    if stop.requested and step < config.steps:  # Ctrl-C: the last whole step's checkpoint is written; no weights
        raise KeyboardInterrupt
    model.eval()
    return TrainResult(losses=losses, bce=bces, wall_s=time.monotonic() - started, steps_done=step,
                       stopped_early=stopped_early, model=model, resumed_from_step=start_step)


def _steps(data: PunctureDataset, config: TrainConfig, model: PunctureNet, optimizer: torch.optim.Optimizer,
           rng: np.random.Generator, start_step: int, checkpoint: Path | None, identity: dict[str, Any],
           stop: _StopRequest, bar: Any, losses: list[float], bces: list[float], started: float) -> int:
    """The optimizer steps from `start_step`, until `config.steps`, the time limit or a Ctrl-C; returns the
    steps done. A stop before the end writes a checkpoint at that step boundary (exact to resume from)."""
    spec = WindowSpec(config.model.window_length, config.model.window_stride)
    offsets = torch.arange(0, spec.span_frames + 1, spec.stride)
    win_idx = torch.arange(config.chunk_windows)[:, None] + offsets[None, :]  # (K, T) into the chunk
    punctured = np.nonzero(data.puncture_frame >= 0)[0]
    crops = torch.from_numpy(data.crops)
    for step in range(start_step, config.steps):
        timed_out = (time.monotonic() - started) / 60.0 > config.max_minutes
        if timed_out or stop.requested:
            if timed_out:
                _log.warning("training stopped at the time limit", step=step, max_minutes=config.max_minutes)
            if checkpoint is not None and step > start_step:
                _save_checkpoint(checkpoint, model, optimizer, rng, step, identity)
                _log.info("checkpoint written", checkpoint=str(checkpoint), step=step)
            return step
        for group in optimizer.param_groups:
            group["lr"] = _lr(step, config)
        half = config.batch_clips // 2
        chosen = np.concatenate([rng.choice(punctured, half) if punctured.size else
                                 rng.integers(0, data.clips, half),
                                 rng.integers(0, data.clips, config.batch_clips - half)])
        frames, labels = zip(*(_chunk(rng, data, int(c), spec, config.chunk_windows, config.transition_fraction)
                               for c in chosen), strict=True)
        idx = torch.from_numpy(np.stack(frames))  # (B, L)
        y = torch.from_numpy(np.stack(labels)).reshape(-1)  # (B*K,)
        b, length = idx.shape
        x = normalize_crops(crops[idx.reshape(-1)])  # (B*L, H, W)
        maps = model.encode(x)
        feats = maps.mean(dim=(2, 3)).reshape(b, length, -1)
        windows = feats[:, win_idx]  # (B, K, T, C)
        logits = model.head(windows.reshape(b * config.chunk_windows, spec.length, -1))
        bce = F.binary_cross_entropy_with_logits(logits, y)
        loss = bce
        if config.aux_weight > 0:
            pick = torch.from_numpy(rng.choice(length, config.aux_frames, replace=False))
            sel = (torch.arange(b)[:, None] * length + pick[None, :]).reshape(-1)
            recon = model.decoder(maps[sel]).squeeze(1)
            loss = bce + config.aux_weight * F.mse_loss(recon, x[sel])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        optimizer.step()
        losses.append(float(loss.detach()))
        bces.append(float(bce.detach()))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{losses[-1]:.3f}", bce=f"{bces[-1]:.3f}")
        if checkpoint is not None and (step + 1) % config.checkpoint_every == 0:
            _save_checkpoint(checkpoint, model, optimizer, rng, step + 1, identity)
    return config.steps


def _save_checkpoint(path: Path, model: PunctureNet, optimizer: torch.optim.Optimizer,
                     rng: np.random.Generator, step: int, identity: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(), "step": step, "identity": identity}, tmp)
    tmp.replace(path)


@torch.no_grad()
def clip_probabilities(model: PunctureNet, crops: NDArray[np.uint8]) -> NDArray[np.float64]:
    """p(puncture) on every frame of one clip, window by window as the detector sees it (padded start)."""
    c = model.config
    spec = WindowSpec(c.window_length, c.window_stride)
    feats = model.frame_features(torch.from_numpy(crops))
    idx = torch.from_numpy(np.stack([spec.indices(t) for t in range(crops.shape[0])]))
    return torch.sigmoid(model.head(feats[idx])).double().numpy()


def evaluate_model(model: PunctureNet, data: PunctureDataset, rule: ConfirmationRule | None = None) -> dict[str, Any]:
    """Frame- and clip-level metrics on `data` with the detector's confirmation rule.

    Returns frame accuracy / precision / recall / ROC AUC at the rule's threshold, and per clip:
    detection delay in frames (first confirmed frame − puncture frame), misses, and false alarms
    (a confirmed detection before the puncture, or in a clip without one).
    """
    rule = rule or ConfirmationRule()
    model.eval()
    probs, labels = [], []
    delays: list[int] = []
    missed = false_alarms = punctured = negatives = 0
    for i in range(data.clips):
        crops, y = data.clip(i)
        p = clip_probabilities(model, crops)
        probs.append(p)
        labels.append(y)
        first = rule.first_detection(p)
        pf = int(data.puncture_frame[i])
        if pf >= 0:
            punctured += 1
            if first is not None and first < pf:
                false_alarms += 1
            elif first is None:
                missed += 1
            else:
                delays.append(first - pf)
        else:
            negatives += 1
            if first is not None:
                false_alarms += 1
    prob, lab = np.concatenate(probs), np.concatenate(labels).astype(bool)
    pred = prob >= rule.threshold
    tp, fp = int((pred & lab).sum()), int((pred & ~lab).sum())
    from rvc_bt.stats import summarize

    return {"clips": data.clips, "punctured_clips": punctured, "negative_clips": negatives,
            "frames": int(lab.size), "frame_accuracy": float((pred == lab).mean()),
            "frame_precision": tp / max(tp + fp, 1), "frame_recall": tp / max(int(lab.sum()), 1),
            "roc_auc": _auc(prob, lab), "missed": missed, "false_alarms": false_alarms,
            "delay_frames": summarize(delays), "threshold": rule.threshold, "confirm_frames": rule.confirm_frames}


def _auc(scores: NDArray[np.float64], labels: NDArray[np.bool_]) -> float | None:
    """ROC AUC by the rank statistic (ties averaged); None when one class is absent."""
    pos, neg = int(labels.sum()), int((~labels).sum())
    if pos == 0 or neg == 0:
        return None
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(scores.size)
    ranks[order] = np.arange(1, scores.size + 1)
    s = scores[order]
    # average ranks over ties
    _, first, counts = np.unique(s, return_index=True, return_counts=True)
    for f, c in zip(first, counts, strict=True):
        if c > 1:
            ranks[order[f:f + c]] = f + (c + 1) / 2.0
    return float((ranks[labels].sum() - pos * (pos + 1) / 2.0) / (pos * neg))


def train_and_save(data: PunctureDataset, out: Path, config: TrainConfig, validation: PunctureDataset | None = None,
                   progress: bool = False) -> dict[str, Any]:
    """Train, evaluate on `validation` (held-out eyes) when given, and write the weights to `out`; a training
    stopped at its time limit writes none (`weights_written` False: its checkpoint resumes it).

    Raises:
        UsageError: before any training, when `validation`'s crops do not fit the network (besides
            `train_model`'s own checks).
        WeightsWriteError: `out` could not be written (it keeps what it held; the summary is on stderr).
    """
    if validation is not None and validation.crops.shape[1] != config.model.crop_px:
        raise UsageError(f"train puncture: --val crops are {validation.crops.shape[1]} px, the model expects "
                         f"{config.model.crop_px} px (generate it with `rvc-bt dataset puncture --crop-px "
                         f"{config.model.crop_px}`)")
    checkpoint = out.with_name(out.stem + ".ckpt")
    result = train_model(data, config, checkpoint=checkpoint, progress=progress)
    summary: dict[str, Any] = {
        "data": {"seed": data.manifest.get("seed"), "sha256": data.manifest.get("sha256"),
                 "clips": data.clips, "counts": data.manifest.get("counts")},
        "train": config.as_dict(), "wall_s": result.wall_s, "steps_done": result.steps_done,
        "resumed_from_step": result.resumed_from_step, "stopped_early": result.stopped_early,
        "loss_first50": float(np.mean(result.losses[:50])) if result.losses else None,
        "loss_last50": float(np.mean(result.losses[-50:])) if result.losses else None,
        "bce_last50": float(np.mean(result.bce[-50:])) if result.bce else None,
    }
    summary["weights_written"] = not result.stopped_early
    if result.stopped_early:  # a part of the training must not replace `out` (the shipped weights, say)
        summary["checkpoint"] = str(checkpoint)
        _log.warning("puncture weights not written: stopped at the time limit", out=str(out),
                     steps=result.steps_done, of=config.steps, checkpoint=str(checkpoint))
        return summary
    if validation is not None:
        summary["validation"] = {"seed": validation.manifest.get("seed"),
                                 "sha256": validation.manifest.get("sha256"),
                                 **evaluate_model(result.model, validation)}
    save_weights(result.model, out, summary)
    _log.info("puncture weights written", out=str(out), wall_s=round(result.wall_s, 1), steps=result.steps_done)
    return summary
