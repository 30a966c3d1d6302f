"""Puncture clips rendered from the simulator in-process, labelled per frame from its truth (issue 5).

Each clip is one insertion on a randomized eye: the tip is placed just above a vein, lowered along −Z
until the tissue reports contact, held a moment, then inserted along the needle-tip axis. Kinds:
``puncture`` (insert until the vein pops, then a few frames more), ``no_puncture`` (stop pushing below the
vein's puncture force and hold), ``contact_only`` (hold after contact). A frame is labelled 1 from the first
frame at or after the truth puncture event. 70 % of clips keep lowering 0–40 µm after contact before the hold, as a
contact detector's latency does. Frames are stored as uint8 grayscale crops centred where the
executive will centre them: on the tip found by the real `TipTracker` (prior: kinematics through the prior
calibration), so its glitches and its lag when the tip vanishes into the lumen are in the data; 20 % of
clips (and frames the tracker loses) use the TRUE tip instead. 25 % of clips have the crop centre 6–20 px
off the tip along the needle (a tracker locked onto the shaft or a vein edge). Otherwise a per-clip bias
and per-frame jitter of a few pixels come on top, with extra per-clip blur, gain and noise over the eye's
own randomized look.

Storage: one `clips.npz` (crops, labels, per-clip tables) and `manifest.json` (seed, counts, SHA-256 over
the arrays). Deterministic for (seed, clips, crop size). Eye seeds are 1_000_000 + 10_000·seed + i, so
datasets of different seeds never share an eye and small eval seeds are never training eyes; they are stored
as int64, which bounds the seed (MAX_SEED). Both files are written beside their place and renamed over it, so
a failed write (a full disk) leaves the dataset that was there whole; loading refuses a truncated or corrupt
file with a message that says how to regenerate it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import struct
import uuid
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any, Literal

import cv2
import numpy as np
from numpy.lib.npyio import NpzFile
from numpy.typing import NDArray

from rvc_bt.errors import RvcError, UsageError
from rvc_bt.log import get_logger
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.tip_tracker import TipPrior, TipTracker
from rvc_bt.puncture.windows import crop_gray
from sim.server import SimRig, StepOutput

Array = NDArray[np.float64]
ClipKind = Literal["puncture", "no_puncture", "contact_only"]
KINDS: tuple[ClipKind, ...] = ("puncture", "no_puncture", "contact_only")
KIND_WEIGHTS = (0.7, 0.15, 0.15)
CLIPS_PER_EYE = 8
CROP_PX = 64
CROP_RANGE_PX = (32, 128)  # crop sizes a dataset may have (`rvc-bt train puncture` takes only the model's)
DT_S = 1.0 / 60.0
STATE_CODES = {"free": 0, "contact": 1, "retina_contact": 2, "sliding": 3, "in_lumen": 4, "lower_wall": 5,
               "through": 6}
FORMAT_VERSION = 3
OFF_TIP_FRACTION = 0.25  # clips whose crop centre sits 6-20 px off the tip along the needle (tracker failure)
TRACKED_FRACTION = 0.8  # clips cropped around the tracked tip; the rest around the true tip
EYE_SEED_BASE = 1_000_000  # eye seeds below this are the evaluations' (never training eyes)
EYES_PER_SEED = 10_000  # eye seeds of one dataset seed: datasets of different seeds never share an eye
# eye seeds are stored as int64 (clips.npz): the largest dataset seed whose last eye still fits
MAX_SEED = (int(np.iinfo(np.int64).max) - EYE_SEED_BASE - (EYES_PER_SEED - 1)) // EYES_PER_SEED
NPZ_NAME, MANIFEST_NAME = "clips.npz", "manifest.json"
REQUIRED_ARRAYS = ("crops", "labels", "clip_start", "puncture_frame", "kind", "eye_seed")
_log = get_logger("rvc_bt.datasets.puncture")


class DatasetWriteError(RvcError, OSError):
    """A dataset that could not be written (a full disk); the folder keeps what it held (CLI exit code 1)."""


def eye_seed_for(dataset_seed: int, index: int) -> int:
    """The eye seed of the `index`-th eye of a dataset generated with `dataset_seed`."""
    return EYE_SEED_BASE + EYES_PER_SEED * int(dataset_seed) + int(index)


def check_seed(flag: str, seed: int) -> int:
    """`seed` if it is in 0..MAX_SEED: the simulator takes eye seeds >= 0 and clips.npz stores them as int64
    (a larger seed rendered every clip, then failed with an OverflowError when the arrays were built).

    Raises:
        UsageError: naming `flag`, the value and the range.
    """
    if not 0 <= seed <= MAX_SEED:
        raise UsageError(f"{flag} {seed}: expected an integer in 0..{MAX_SEED} (eye seeds "
                         f"{EYE_SEED_BASE} + {EYES_PER_SEED}·seed + i are stored as 64-bit integers)")
    return seed


def check_crop_px(flag: str, crop_px: int) -> int:
    """`crop_px` if it is in CROP_RANGE_PX (what `crop_gray` and the network's stages make sense for).

    Raises:
        UsageError: naming `flag`, the value and the range.
    """
    low, high = CROP_RANGE_PX
    if not low <= crop_px <= high:
        raise UsageError(f"{flag} {crop_px}: expected an integer in {low}..{high} (pixels)")
    return crop_px


@dataclass(frozen=True)
class _Command:
    """A joint-velocity command in the shape SimRobot.submit reads."""

    seq: int
    deadline_s: float
    dq: tuple[float, ...]


class RigDriver:
    """Drives an in-process SimRig by tip velocity (resolved rate, RCM held), one control step per call."""

    def __init__(self, rig: SimRig) -> None:
        self.rig = rig
        self.model = rig.robot.model
        self.step_index = 0

    def _solve(self, q: Array, tip_delta_m: Array, rcm_gain: float) -> Array:
        kin = self.model.kinematics(q)
        a = np.vstack([kin.tip_jacobian, self.model.rcm_jacobian(kin)])
        b = np.concatenate([tip_delta_m, -rcm_gain * self.model.rcm_error(kin)])
        return np.asarray(np.linalg.lstsq(a, b, rcond=None)[0], dtype=np.float64)

    def place_tip(self, target_m: Array, tolerance_m: float = 0.05e-6) -> None:
        """Teleport the robot (at rest, before the first step) so the tip sits at `target_m` with the RCM held."""
        if self.step_index != 0:
            raise UsageError("RigDriver.place_tip: only before the first step (the rig is already running)")
        q = self.model.neutral()
        for _ in range(50):
            kin = self.model.kinematics(q)
            err = np.asarray(target_m, dtype=np.float64) - kin.tip_m
            if float(np.linalg.norm(err)) < tolerance_m and float(np.linalg.norm(self.model.rcm_error(kin))) < 1e-7:
                break
            q = q + self._solve(q, err, 1.0)
        kin = self.model.kinematics(q)
        miss = float(np.linalg.norm(np.asarray(target_m) - kin.tip_m))
        if miss > 1e-6:
            raise UsageError(f"RigDriver.place_tip: IK missed {np.asarray(target_m)} by {miss * 1e6:.2f} µm")
        self.rig.robot.q = q
        self.rig.robot.dq = np.zeros(self.model.nq)

    def tip_axis(self) -> Array:
        """Unit tip-segment axis (elbow → tip) at the current configuration."""
        return np.asarray(self.model.kinematics(self.rig.robot.q).tip_axis, dtype=np.float64)

    def step(self, tip_velocity_m_s: Array) -> StepOutput:
        """Command the tip velocity for one control period and advance the rig (one step of latency)."""
        dq = self._solve(self.rig.robot.q, np.asarray(tip_velocity_m_s, dtype=np.float64), 0.5 / DT_S)
        k = self.step_index
        self.rig.robot.submit(_Command(seq=k, deadline_s=(k + 3) * DT_S, dq=tuple(float(v) for v in dq)))
        out = self.rig.step(k * DT_S, (k + 1) * DT_S, (k + 1) % 2 == 0)
        self.step_index += 1
        return out


@dataclass(frozen=True)
class ClipPlan:
    """Everything random about one clip, drawn up front so a clip is reproducible from its plan."""

    kind: ClipKind
    goal_index: int
    goal_offset_m: tuple[float, float]
    start_height_m: float
    lower_speed_m_s: float
    contact_overshoot_m: float  # keep lowering this far after contact (a contact detector's latency)
    pause_frames: int
    insert_speed_m_s: float
    force_fraction: float  # no_puncture: stop pushing at this fraction of the vein's puncture force
    post_insert_frames: int  # puncture: frames of further insertion after the pop
    post_frames: int  # frames held still at the end
    tracked: bool  # crop around the TipTracker's tip (else the true tip)
    crop_bias_px: tuple[float, float]
    jitter_px: float
    blur_sigma_px: float
    gain: float
    noise_sigma: float


def draw_plan(rng: np.random.Generator, kind: ClipKind, goal_count: int) -> ClipPlan:
    """Draw a clip plan of `kind` on an eye with `goal_count` goal points."""
    tracked = bool(rng.random() < TRACKED_FRACTION)
    bias = np.clip(rng.normal(0.0, 0.7 if tracked else 1.5, 2), -4.0, 4.0)
    if rng.random() < OFF_TIP_FRACTION:  # a tracker locked onto the shaft or the vein edge for the whole clip
        bias = np.array([rng.choice([-1.0, 1.0]) * rng.uniform(6.0, 20.0), rng.normal(0.0, 3.0)])
    overshoot = float(rng.uniform(0.0, 40e-6)) if rng.random() < 0.7 else 0.0
    return ClipPlan(
        kind=kind,
        goal_index=int(rng.integers(0, goal_count)),
        goal_offset_m=(float(rng.normal(0, 8e-6)), float(rng.normal(0, 8e-6))),
        start_height_m=float(rng.uniform(15e-6, 45e-6)),
        lower_speed_m_s=float(rng.uniform(0.1e-3, 0.3e-3)),
        contact_overshoot_m=overshoot,
        pause_frames=int(rng.integers(0, 8)),
        insert_speed_m_s=float(rng.uniform(0.1e-3, 0.4e-3)),
        force_fraction=float(rng.uniform(0.3, 0.9)) if kind == "no_puncture" else 0.0,
        post_insert_frames=int(rng.integers(1, 9)),
        post_frames=int(rng.integers(6, 16)),
        tracked=tracked,
        crop_bias_px=(float(bias[0]), float(bias[1])),
        jitter_px=float(rng.uniform(0.1, 0.4)) if tracked else float(rng.uniform(0.2, 1.0)),
        blur_sigma_px=float(rng.uniform(0.3, 1.2)) if rng.random() < 0.5 else 0.0,
        gain=float(rng.uniform(0.85, 1.15)),
        noise_sigma=float(rng.uniform(0.0, 4.0)),
    )


@dataclass
class Clip:
    """One rendered clip: crops (F, S, S) uint8, labels (F,), needle states (F,), and what happened."""

    crops: NDArray[np.uint8]
    labels: NDArray[np.uint8]
    states: NDArray[np.uint8]
    puncture_frame: int  # -1 when no puncture
    contact_frame: int  # -1 when no contact
    puncture_force_n: float
    double_puncture: bool


class _Recorder:
    """Collects a crop and labels on every rendered frame of a clip."""

    def __init__(self, plan: ClipPlan, rng: np.random.Generator, crop_px: int, driver: RigDriver) -> None:
        self.plan, self.rng, self.crop_px, self.driver = plan, rng, crop_px, driver
        cam = driver.rig.camera
        self.calibration = CameraRobotCalibration.prior(cam.width_px, cam.height_px, cam.px_per_mm)
        self.tracker = TipTracker()
        self.tracker_lost = 0
        self.crops: list[NDArray[np.uint8]] = []
        self.labels: list[int] = []
        self.states: list[int] = []
        self.puncture_frame = -1
        self.contact_frame = -1
        self.double = False

    def add(self, out: StepOutput, punctured: bool) -> None:
        truth = out.truth.data
        if any(e["type"] == "double_puncture" for e in truth["events"]):
            self.double = True
        if out.frame is None:
            return
        p = self.plan
        u, v = truth["tip_px"]
        if p.tracked:
            kin = self.driver.model.kinematics(self.driver.rig.robot.q)
            cal = self.calibration
            prior = TipPrior(tuple(float(x) for x in cal.project(kin.tip_m)),  # type: ignore[arg-type]
                             cal.direction(kin.tip_axis))
            estimate = self.tracker.update(out.frame.image, prior)
            if estimate.uv_px is not None:
                u, v = estimate.uv_px
            else:
                self.tracker_lost += 1
        jitter = self.rng.normal(0.0, p.jitter_px, 2)
        centre = (u + p.crop_bias_px[0] + jitter[0], v + p.crop_bias_px[1] + jitter[1])
        crop = crop_gray(out.frame.image, centre, self.crop_px).astype(np.float32)
        if p.blur_sigma_px > 0:
            crop = np.asarray(cv2.GaussianBlur(crop, (0, 0), p.blur_sigma_px), np.float32)
        crop = crop * p.gain + self.rng.normal(0.0, p.noise_sigma, crop.shape).astype(np.float32)
        self.crops.append(np.clip(crop + 0.5, 0, 255).astype(np.uint8))
        state = str(truth["needle_state"])
        if punctured and self.puncture_frame < 0:
            self.puncture_frame = len(self.labels)
        if state != "free" and self.contact_frame < 0:
            self.contact_frame = len(self.labels)
        self.labels.append(1 if punctured else 0)
        self.states.append(STATE_CODES[state])


def render_clip(rig: SimRig, plan: ClipPlan, rng: np.random.Generator, crop_px: int = CROP_PX) -> Clip:
    """Run one insertion on a fresh rig following `plan` and record its labelled crops (blocks; CPU)."""
    scene = rig.scene
    goals = scene.goal_points_m()
    gx, gy, vein_index = goals[plan.goal_index]
    gx, gy = gx + plan.goal_offset_m[0], gy + plan.goal_offset_m[1]
    top_m, _ = scene.surface_height_m(float(gx), float(gy))
    force_n = float(scene.veins[int(vein_index)].puncture_force_n)
    driver = RigDriver(rig)
    driver.place_tip(np.array([gx, gy, top_m + plan.start_height_m]))
    rec = _Recorder(plan, rng, crop_px, driver)

    def run(velocity: Array, steps: int, until: Callable[[StepOutput], bool] | None = None) -> bool:
        for _ in range(steps):
            out = driver.step(velocity)
            rec.add(out, rig.metrics.first_puncture_s is not None)
            if until is not None and until(out):
                return True
        return False

    down = np.array([0.0, 0.0, -plan.lower_speed_m_s])
    max_lower = int((plan.start_height_m + 60e-6) / plan.lower_speed_m_s / DT_S) + 2
    touched = run(down, max_lower, lambda o: o.truth.data["needle_state"] != "free")
    if touched and plan.contact_overshoot_m > 0:
        run(down, int(plan.contact_overshoot_m / plan.lower_speed_m_s / DT_S),
            lambda o: rig.metrics.first_puncture_s is not None)
    zero = np.zeros(3)
    run(zero, 2 * plan.pause_frames + 2)
    if touched and plan.kind != "contact_only":
        velocity = driver.tip_axis() * plan.insert_speed_m_s
        max_insert = int(900e-6 / plan.insert_speed_m_s / DT_S)
        if plan.kind == "puncture":
            popped = run(velocity, max_insert, lambda o: rig.metrics.first_puncture_s is not None)
            if popped:
                run(velocity, 2 * plan.post_insert_frames)
        else:
            limit = plan.force_fraction * force_n
            run(velocity, max_insert, lambda o: float(o.truth.data["force_n"]) >= limit
                or rig.metrics.first_puncture_s is not None)
    run(zero, 2 * plan.post_frames)
    return Clip(crops=np.stack(rec.crops), labels=np.asarray(rec.labels, np.uint8),
                states=np.asarray(rec.states, np.uint8), puncture_frame=rec.puncture_frame,
                contact_frame=rec.contact_frame, puncture_force_n=force_n, double_puncture=rec.double)


def _kinds(rng: np.random.Generator, clips: int) -> list[ClipKind]:
    """Clip kinds in the KIND_WEIGHTS proportions (exact counts, shuffled)."""
    counts = [int(round(w * clips)) for w in KIND_WEIGHTS]
    counts[0] += clips - sum(counts)
    kinds: list[ClipKind] = [k for k, n in zip(KINDS, counts, strict=True) for _ in range(n)]
    return [kinds[i] for i in rng.permutation(len(kinds))]


def arrays_digest(arrays: dict[str, NDArray[Any]]) -> str:
    """SHA-256 over the arrays (name, dtype, shape, bytes) in name order: equal digests = equal data."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def generate_puncture_dataset(out_dir: Path, seed: int, clips: int, crop_px: int = CROP_PX,
                              progress: bool = False) -> dict[str, Any]:
    """Render `clips` clips into `out_dir` (clips.npz + manifest.json); returns the manifest (blocks; CPU).

    Raises:
        UsageError: clips < 1, seed outside 0..MAX_SEED or crop size outside 32..128 (before any work).
        DatasetWriteError: the files could not be written; a dataset already in `out_dir` is left whole.
    """
    if clips < 1:
        raise UsageError(f"dataset puncture: --clips must be >= 1, got {clips}")
    check_seed("dataset puncture: --seed", seed)
    check_crop_px("dataset puncture: --crop-px", crop_px)
    arrays = _render_arrays(seed, clips, crop_px, progress)
    manifest = _manifest(arrays, seed, clips, crop_px)
    write_dataset(out_dir, arrays, manifest)
    _log.info("puncture dataset written", out=str(out_dir), clips=clips, frames=manifest["frames"],
              punctures=manifest["counts"]["puncture"], sha256=manifest["sha256"])
    return manifest


def _render_arrays(seed: int, clips: int, crop_px: int, progress: bool) -> dict[str, NDArray[Any]]:
    """Render every clip and gather the dataset's arrays (frames concatenated, per-clip tables)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x9C7]))
    kinds = _kinds(rng, clips)
    crops: list[NDArray[np.uint8]] = []
    labels: list[NDArray[np.uint8]] = []
    states: list[NDArray[np.uint8]] = []
    table: dict[str, list[Any]] = {k: [] for k in ("eye_seed", "kind", "puncture_frame", "contact_frame",
                                                    "puncture_force_n", "double_puncture", "insert_speed_m_s")}
    bar = _progress(clips, progress)
    for i, kind in enumerate(kinds):
        eye_seed = eye_seed_for(seed, i // CLIPS_PER_EYE)
        clip_rng = np.random.default_rng(np.random.SeedSequence([int(seed), i, 0xC11]))
        rig = SimRig(eye_seed)
        plan = draw_plan(clip_rng, kind, rig.scene.goal_points_m().shape[0])
        clip = render_clip(rig, plan, clip_rng, crop_px)
        crops.append(clip.crops)
        labels.append(clip.labels)
        states.append(clip.states)
        for key, value in (("eye_seed", eye_seed), ("kind", KINDS.index(kind)),
                           ("puncture_frame", clip.puncture_frame), ("contact_frame", clip.contact_frame),
                           ("puncture_force_n", clip.puncture_force_n), ("double_puncture", clip.double_puncture),
                           ("insert_speed_m_s", plan.insert_speed_m_s)):
            table[key].append(value)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    lengths = np.array([c.shape[0] for c in crops], np.int64)
    return {
        "crops": np.concatenate(crops), "labels": np.concatenate(labels), "states": np.concatenate(states),
        "clip_start": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "eye_seed": np.asarray(table["eye_seed"], np.int64), "kind": np.asarray(table["kind"], np.int64),
        "puncture_frame": np.asarray(table["puncture_frame"], np.int64),
        "contact_frame": np.asarray(table["contact_frame"], np.int64),
        "puncture_force_n": np.asarray(table["puncture_force_n"], np.float64),
        "double_puncture": np.asarray(table["double_puncture"], np.bool_),
        "insert_speed_m_s": np.asarray(table["insert_speed_m_s"], np.float64),
    }


def _manifest(arrays: dict[str, NDArray[Any]], seed: int, clips: int, crop_px: int) -> dict[str, Any]:
    """The manifest of a rendered dataset: what made it, its counts and the SHA-256 over its arrays."""
    punctured = arrays["puncture_frame"] >= 0
    return {
        "format_version": FORMAT_VERSION, "kind": "puncture", "seed": int(seed), "clips": int(clips),
        "crop_px": int(crop_px), "frames": int(arrays["crops"].shape[0]),
        "eye_seeds": sorted({int(s) for s in arrays["eye_seed"]}),
        "counts": {"puncture": int(punctured.sum()),
                   "no_puncture_insertion": int(((arrays["kind"] != 2) & ~punctured).sum()),
                   "contact_only": int((arrays["kind"] == 2).sum()),
                   "no_contact": int((arrays["contact_frame"] < 0).sum()),
                   "double_puncture": int(arrays["double_puncture"].sum()),
                   "positive_frames": int(arrays["labels"].sum())},
        "puncture_force_mn": {"min": float(arrays["puncture_force_n"][punctured].min() * 1e3) if punctured.any()
                              else None,
                              "max": float(arrays["puncture_force_n"][punctured].max() * 1e3) if punctured.any()
                              else None},
        "sha256": arrays_digest(arrays),
    }


def write_dataset(out_dir: Path, arrays: dict[str, NDArray[Any]], manifest: dict[str, Any]) -> None:
    """Put clips.npz and manifest.json in `out_dir` (created), each written beside its place, then renamed.

    A full disk or a file-size limit strikes while the temporary files are written, before either rename, so
    a dataset already in `out_dir` stays whole and its two files still agree (renames need no space).

    Raises:
        DatasetWriteError: naming the file and the reason; no temporary file is left behind.
    """
    manifest_bytes = (json.dumps(manifest, indent=2) + "\n").encode()
    writers: tuple[tuple[str, Callable[[IO[bytes]], object]], ...] = (
        (NPZ_NAME, lambda fh: np.savez_compressed(fh, **arrays)),  # type: ignore[arg-type]
        (MANIFEST_NAME, lambda fh: fh.write(manifest_bytes)))
    staged: list[tuple[Path, Path]] = []
    renamed = 0
    target = out_dir / NPZ_NAME
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        for name, write in writers:
            target = out_dir / name
            staged.append((_write_beside(target, write), target))
        for tmp, target in staged:
            os.replace(tmp, target)
            renamed += 1
        _fsync_folder(out_dir)
    except BaseException as exc:
        for tmp, _ in staged[renamed:]:
            tmp.unlink(missing_ok=True)
        if not isinstance(exc, OSError):
            raise
        raise DatasetWriteError(f"dataset puncture: --out {out_dir}: could not write {target} "
                                f"({exc.strerror or exc}); {_what_is_left(out_dir, renamed)}") from None


def _write_beside(target: Path, write: Callable[[IO[bytes]], object]) -> Path:
    """Write a temporary file next to `target` (same folder: same file system, so a rename moves it in)
    with `write`, flushed to disk; returns its path. On an error it is removed and the error goes on."""
    tmp = target.with_name(f".{target.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "xb") as fh:  # the process's umask applies, as for any file (mkstemp makes 0o600)
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def _fsync_folder(folder: Path) -> None:
    """Flush the folder's entries (the renames) to disk where the platform allows it: cheap, best effort."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _what_is_left(out_dir: Path, renamed: int) -> str:
    """What a failed write left in `out_dir`, for the error message."""
    if renamed:
        return (f"{NPZ_NAME} was replaced but {MANIFEST_NAME} was not, so the dataset there no longer loads: "
                f"run the command again")
    if (out_dir / NPZ_NAME).exists() or (out_dir / MANIFEST_NAME).exists():
        return "the dataset already there is unchanged"
    return "nothing was written"


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="clip", desc="puncture clips")


@dataclass
class PunctureDataset:
    """A loaded dataset: all frames concatenated, clip boundaries in `clip_start` (C+1,)."""

    crops: NDArray[np.uint8]
    labels: NDArray[np.uint8]
    clip_start: NDArray[np.int64]
    puncture_frame: NDArray[np.int64]
    kind: NDArray[np.int64]
    eye_seed: NDArray[np.int64]
    manifest: dict[str, Any]

    @property
    def clips(self) -> int:
        """Number of clips."""
        return int(self.clip_start.shape[0] - 1)

    def clip(self, index: int) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """(crops, labels) of clip `index`."""
        a, b = int(self.clip_start[index]), int(self.clip_start[index + 1])
        return self.crops[a:b], self.labels[a:b]


def load_puncture_dataset(data_dir: Path) -> PunctureDataset:
    """Load `data_dir`/clips.npz and manifest.json, checking the hash against the manifest.

    Raises:
        UsageError: the folder or a file is missing, unreadable, truncated or corrupt, or the arrays do not
            match the manifest's hash; the message names the path and how to regenerate the dataset.
    """
    manifest_path, npz_path = data_dir / MANIFEST_NAME, data_dir / NPZ_NAME
    _check_dataset_folder(data_dir)
    for path in (manifest_path, npz_path):
        if not path.is_file():
            raise UsageError(f"puncture dataset {data_dir}: {path.name} is missing (generate it with "
                             f"`rvc-bt dataset puncture --out {data_dir}`)")
    manifest = _read_manifest(manifest_path)
    arrays = _read_arrays(npz_path, _regenerate_hint(data_dir, manifest))
    digest = arrays_digest(arrays)
    if digest != manifest.get("sha256"):
        raise UsageError(f"puncture dataset {npz_path}: sha256 {digest} of its arrays does not match the "
                         f"manifest's {manifest.get('sha256')} (altered, corrupt, or from another dataset); "
                         f"{_regenerate_hint(data_dir, manifest)}")
    missing = [name for name in REQUIRED_ARRAYS if name not in arrays]
    if missing:
        raise UsageError(f"puncture dataset {npz_path}: lacks the array(s) {', '.join(missing)} (not a "
                         f"puncture dataset of this version); {_regenerate_hint(data_dir, manifest)}")
    return PunctureDataset(crops=arrays["crops"], labels=arrays["labels"], clip_start=arrays["clip_start"],
                           puncture_frame=arrays["puncture_frame"], kind=arrays["kind"],
                           eye_seed=arrays["eye_seed"], manifest=manifest)


def _check_dataset_folder(data_dir: Path) -> None:
    """`data_dir` is an existing folder: a file or a typo is named as such, not as a missing manifest.json."""
    if not data_dir.exists():
        raise UsageError(f"puncture dataset {data_dir}: no such folder (a dataset is a folder with {NPZ_NAME} "
                         f"and {MANIFEST_NAME}: generate one with `rvc-bt dataset puncture --out {data_dir}`)")
    if not data_dir.is_dir():
        what = "is a file" if data_dir.is_file() else "exists and is not a folder"
        raise UsageError(f"puncture dataset {data_dir}: {what}, not a dataset folder (expected the folder "
                         f"`rvc-bt dataset puncture --out DIR` wrote, with {NPZ_NAME} and {MANIFEST_NAME})")


def _read_manifest(path: Path) -> dict[str, Any]:
    """The manifest as a JSON object, or a UsageError naming the file and why it does not read."""
    hint = f"regenerate the dataset with `rvc-bt dataset puncture --out {path.parent}`"
    try:
        manifest = json.loads(path.read_text())
    except OSError as exc:
        raise UsageError(f"puncture dataset {path}: cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise UsageError(f"puncture dataset {path}: truncated or corrupt, not JSON ({exc}); {hint}") from None
    if not isinstance(manifest, dict):
        raise UsageError(f"puncture dataset {path}: expected a JSON object (seed, clips, sha256, ...), got "
                         f"{type(manifest).__name__}; {hint}")
    return manifest


# what numpy and zipfile raise on a cut or damaged archive: a missing end record (BadZipFile), a bad CRC
# (BadZipFile), a cut or damaged deflate stream (zlib.error, EOFError), a damaged header (struct.error,
# NotImplementedError for an unknown compression method, ValueError), a seek past the end (OSError)
_CORRUPT_ARCHIVE = (zipfile.BadZipFile, zlib.error, EOFError, struct.error, NotImplementedError, ValueError,
                    KeyError, OSError)


def _read_arrays(path: Path, hint: str) -> dict[str, NDArray[Any]]:
    """Every array of the archive at `path`; a UsageError naming it when it cannot be read or decoded."""
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise UsageError(f"puncture dataset {path}: cannot read it ({exc.strerror or exc})") from None
    with fh:
        try:
            loaded = np.load(fh)  # allow_pickle=False: pickled data or an object array is refused (ValueError)
            if isinstance(loaded, NpzFile):
                with loaded:
                    return {name: loaded[name] for name in loaded.files}
        except _CORRUPT_ARCHIVE as exc:
            raise UsageError(f"puncture dataset {path}: truncated or corrupt ({_error_name(exc)}: {exc}); "
                             f"{hint}") from None
    raise UsageError(f"puncture dataset {path}: holds a single array, not the dataset's .npz archive; {hint}")


def _error_name(exc: BaseException) -> str:
    """`BadZipFile` → `zipfile.BadZipFile`, `zlib.error` stays `zlib.error`; builtins keep their bare name."""
    kind = type(exc)
    return kind.__name__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__name__}"


def _regenerate_hint(data_dir: Path, manifest: dict[str, Any]) -> str:
    """How to make the dataset again: the command with the seed, clips and crop size the manifest records."""
    flags = [f"--out {data_dir}"]
    for key, flag in (("seed", "--seed"), ("clips", "--clips"), ("crop_px", "--crop-px")):
        value = manifest.get(key)
        if isinstance(value, int) and not isinstance(value, bool) and not (key == "crop_px" and value == CROP_PX):
            flags.append(f"{flag} {value}")
    return f"regenerate it with `rvc-bt dataset puncture {' '.join(flags)}`"


def plan_as_dict(plan: ClipPlan) -> dict[str, Any]:
    """JSON-ready form of a plan (for debugging a clip)."""
    return asdict(plan)


def clip_duration_s(frames: int) -> float:
    """Duration of `frames` camera frames."""
    return frames / 30.0 if frames >= 0 else math.nan
