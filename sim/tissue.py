"""Needle–tissue physics: where the needle tip actually is, given where the kinematics put it.

The robot gives the NOMINAL tip; this module decides the ACTUAL tip and the tissue events, in the eye's
own frame (the server subtracts the eye motion first). States:

- ``free``: the tip follows the nominal tip until it goes below the scene surface → CONTACT.
- ``contact`` (vein upper wall) / ``retina_contact`` (bare retina): the tip sticks at the contact point;
  needle and tissue are springs in series, F = k_series·(nominal − contact)·(−n) and the tissue is
  indented by F/k_tissue. The needle takes up F/k_needle by bending: the renderer bows the tip segment
  sideways (side per eye and vein, `TissueStep.bow_side`); once that deflection passes the static
  friction (`stick_deflection_m`) the tip skids forward along the projected needle axis (when `step` is
  given it), a fraction of the excess deflection, up to `skid_max_m`.
  F ≥ the vein's puncture force → PUNCTURE (the tip pops to the nominal tip: the bow relaxes); on bare
  retina F > ~3 mN or a lateral
  drag > ~20 µm → TISSUE DAMAGE. A vein met far off-centre (|d| > 0.8 r) is ``sliding``: the tip slides off
  beside the vein (no puncture) and may then touch the retina.
- ``in_lumen``: the tip follows the nominal tip, clamped inside the lumen; pulling back up exits (free).
- ``lower_wall``: contact with the lower vein wall from inside; F ≥ threshold → DOUBLE PUNCTURE →
  ``through`` (the tip follows the nominal tip into the retina).

Deterministic for a seed (per-vein stiffness randomized ±20 %). Not the place for rendering or robot limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from rvc_bt.model.eye import EyeGeometry
from sim.shallow_copy import shallow_copy

Array = NDArray[np.float64]
NeedleState = Literal["free", "contact", "retina_contact", "sliding", "in_lumen", "lower_wall", "through"]
EventType = Literal["contact", "puncture", "double_puncture", "tissue_damage"]


class VeinLike(Protocol):
    """The vein fields the physics reads (sim.veins.Vein provides them)."""

    centreline_m: Any  # (N, 2) or (N, 3) points along the vein, metres; only x, y are used
    radius_m: float
    puncture_force_n: float
    wall_thickness_m: float


class SceneLike(Protocol):
    """The scene fields the physics reads (sim.scene.EyeScene provides them)."""

    @property
    def eye(self) -> EyeGeometry: ...

    @property
    def veins(self) -> Sequence[Any]: ...

    def surface_height_m(self, x_m: float, y_m: float) -> tuple[float, int | None]: ...


@dataclass(frozen=True)
class TissueParams:
    """Stiffnesses and damage thresholds (SI units)."""

    # Stiff enough that the push stored at the strongest wall's puncture (12 mN / ~171 N/m ≈ 70 µm along
    # the normal) is released into the lumen or onto the lower wall without passing it, and reachable
    # within the trees' 300 µm insertion budget; soft enough that the vein visibly indents.
    needle_stiffness_n_m: float = 300.0
    vein_stiffness_n_m: float = 400.0
    vein_stiffness_spread: float = 0.2
    retina_stiffness_n_m: float = 200.0
    retina_damage_force_n: float = 3e-3
    retina_drag_limit_m: float = 20e-6
    slide_off_fraction: float = 0.8
    lower_wall_puncture_factor: float = 1.0
    lumen_margin: float = 0.95  # a clamped tip stays this fraction of the lumen radius from the axis
    stick_deflection_m: float = 4e-6  # needle deflection (F/k_needle) the static friction holds
    skid_fraction: float = 0.3  # then the tip skids forward this fraction of the excess deflection
    skid_max_m: float = 12e-6


@dataclass(frozen=True)
class TissueEvent:
    """A tissue event: what, when (stamp of the step), where (actual tip, eye frame), which vein."""

    type: EventType
    stamp_s: float
    tip_m: tuple[float, float, float]
    vein: int | None
    force_n: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form for the truth stream."""
        return {"type": self.type, "stamp_s": self.stamp_s, "tip_m": list(self.tip_m), "vein": self.vein,
                "force_n": self.force_n}


@dataclass(frozen=True)
class TissueStep:
    """Outcome of one physics step, eye frame."""

    tip_m: Array
    state: NeedleState
    force_n: float
    vein: int | None
    events: tuple[TissueEvent, ...]
    indentation: tuple[int, float, float, float] | None  # (vein, x_m, y_m, depth_m) for the renderer
    bow_side: int = 1  # which side (+1 left of the needle axis seen from above, -1 right) the tip segment bows
    skid_m: float = 0.0  # how far the stuck tip has skidded forward along the needle axis

    @property
    def tip_in_lumen(self) -> bool:
        """True while the tip is inside a vein (lumen or pressing its lower wall)."""
        return self.state in ("in_lumen", "lower_wall")


@dataclass(frozen=True)
class _Section:
    """A point across a vein: lateral offset d (signed, along `lateral`) and height e over the axis."""

    d_m: float
    e_m: float
    lateral: Array  # unit xy vector, zero z
    axis_m: Array  # the axis point (3D) under the cross-section
    radius_m: float  # outer radius of the vein there
    lumen_m: float  # inner (lumen) radius there


class _VeinGeometry:
    """Precomputed segments of one vein's centreline for fast cross-sections."""

    def __init__(self, vein: Any, eye: EyeGeometry) -> None:
        pts = np.asarray(vein.centreline_m, dtype=float)
        if pts.ndim != 2 or len(pts) < 2:
            raise ValueError(f"vein centreline: expected at least 2 points (N, 2), got shape {pts.shape}")
        pts = pts[:, :2]
        self.a = pts[:-1]
        self.ab = pts[1:] - pts[:-1]
        self.len2 = np.maximum(np.einsum("ij,ij->i", self.ab, self.ab), 1e-30)
        self.radii_m = np.broadcast_to(np.asarray(vein.radius_m, dtype=float), (len(pts),)).copy()
        self.wall_m = float(vein.wall_thickness_m)
        self.puncture_force_n = float(vein.puncture_force_n)
        self.eye = eye

    def section(self, p: Array) -> _Section:
        xy = p[:2]
        t = np.clip(np.einsum("ij,ij->i", xy - self.a, self.ab) / self.len2, 0.0, 1.0)
        feet = self.a + t[:, None] * self.ab
        diff = xy - feet
        i = int(np.argmin(np.einsum("ij,ij->i", diff, diff)))
        seg = self.ab[i] / math.sqrt(self.len2[i])
        lateral = np.array([-seg[1], seg[0], 0.0])
        foot = feet[i]
        radius = float(self.radii_m[i] + t[i] * (self.radii_m[i + 1] - self.radii_m[i]))
        d = float(diff[i] @ lateral[:2])
        axis_z = float(self.eye.retina_height_m(foot[0], foot[1])) + radius
        return _Section(d_m=d, e_m=float(p[2]) - axis_z, lateral=lateral,
                        axis_m=np.array([foot[0], foot[1], axis_z]), radius_m=radius,
                        lumen_m=max(radius - self.wall_m, 0.2 * radius))


def _point(section: _Section, d_m: float, e_m: float) -> Array:
    return section.axis_m + d_m * section.lateral + np.array([0.0, 0.0, e_m])


@dataclass
class _Contact:
    point_m: Array
    normal: Array
    k_tissue: float
    vein: int | None
    damaged: bool = False


@dataclass
class _Metrics:
    first_contact_z_m: float | None = None
    first_puncture_z_m: float | None = None
    events: list[TissueEvent] = field(default_factory=list)


class TissueModel:
    """Stateful needle–tissue interaction for one scene; `step` once per control step (~10–40 µs)."""

    def __init__(self, scene: SceneLike, seed: int, params: TissueParams | None = None) -> None:
        self.scene = scene
        self.params = params or TissueParams()
        self.eye: EyeGeometry = scene.eye
        self._veins = [_VeinGeometry(v, self.eye) for v in scene.veins]
        rng = np.random.default_rng([int(seed), 0x7155])
        spread = self.params.vein_stiffness_spread
        k_vein = self.params.vein_stiffness_n_m
        self.vein_stiffness_n_m = [k_vein * (1.0 + spread * float(rng.uniform(-1.0, 1.0)))
                                   for _ in self._veins]
        # No vein top is higher than a diameter above the retina (+ margin for the retina's curvature).
        self._clearance_m = 2.0 * max((float(np.max(v.radii_m)) for v in self._veins), default=0.0) + 20e-6
        # A thin needle buckles out of its plane to one side; which one depends on the eye and the vein.
        sides = np.where(rng.random(len(self._veins) + 1) < 0.5, -1, 1)
        self._bow_sides = [int(v) for v in sides]  # last entry: bare retina
        self.reset()

    def reset(self) -> None:
        """Forget contact and history (the needle is free)."""
        self.state: NeedleState = "free"
        self._contact: _Contact | None = None
        self._vein: int | None = None
        self._prev_nominal: Array | None = None
        self._tip: Array | None = None
        self._tip_axis: Array | None = None  # the last step's elbow→tip axis (`_skid_axis`)
        self._skid_m = 0.0

    def clone(self) -> TissueModel:
        """A copy that steps on its own (SimRig.clone): the contact (whose `damaged` flag a step sets) is
        copied; geometry, stiffnesses and bow sides are shared, and the arrays a step replaces, never edits."""
        twin = shallow_copy(self)
        if self._contact is not None:
            twin._contact = shallow_copy(self._contact)
        return twin

    # -- helpers --------------------------------------------------------------------------------------

    def _height(self, p: Array) -> tuple[float, int | None]:
        z, vein = self.scene.surface_height_m(float(p[0]), float(p[1]))
        return float(p[2]) - float(z), vein

    def _k_series(self, k_tissue: float) -> float:
        k_n = self.params.needle_stiffness_n_m
        return k_n * k_tissue / (k_n + k_tissue)

    def _retina_normal(self, point: Array) -> Array:
        n = self.eye.centre_m - point
        return np.asarray(n / np.linalg.norm(n))

    def _event(self, kind: EventType, stamp_s: float, tip: Array, vein: int | None,
               force_n: float) -> TissueEvent:
        return TissueEvent(type=kind, stamp_s=float(stamp_s),
                           tip_m=(float(tip[0]), float(tip[1]), float(tip[2])), vein=vein,
                           force_n=float(force_n))

    def _retina_contact(self, point: Array) -> _Contact:
        return _Contact(point, self._retina_normal(point), self.params.retina_stiffness_n_m, None)

    def _press(self, nominal: Array, contact: _Contact, skid: bool = True) -> tuple[Array, float, float, float]:
        """Spring-in-series response: (actual tip, force, normal push-in of nominal, lateral drag).

        The tip sits at the indented contact point, skidded forward along the needle axis once the
        needle's deflection F/k_needle passes what the static friction holds.
        """
        delta = nominal - contact.point_m
        along = float(delta @ contact.normal)
        push = max(0.0, -along)
        drag = float(np.linalg.norm(delta - along * contact.normal))
        force = self._k_series(contact.k_tissue) * push
        tip = contact.point_m - contact.normal * (force / contact.k_tissue)
        p = self.params
        excess = force / p.needle_stiffness_n_m - p.stick_deflection_m
        self._skid_m = min(p.skid_max_m, p.skid_fraction * excess) if excess > 0.0 else 0.0
        if not skid:
            self._skid_m = 0.0
        elif self._skid_m > 0.0:
            axis = self._skid_axis()
            if axis is not None:
                tip = tip + self._skid_m * axis
        return tip, force, push, drag

    def _skid_axis(self) -> Array | None:
        """The direction a stuck tip skids in: this step's elbow→tip axis flattened onto XY, unit length
        (None without an axis, or for a vertical one)."""
        if self._tip_axis is None:
            return None
        a = np.array([float(self._tip_axis[0]), float(self._tip_axis[1]), 0.0])
        n = float(np.linalg.norm(a))
        return a / n if n > 1e-9 else None

    def _clamp_in_lumen(self, vein: int, nominal: Array) -> Array:
        sec = self._veins[vein].section(nominal)
        rho = math.hypot(sec.d_m, sec.e_m)
        limit = self.params.lumen_margin * sec.lumen_m
        if rho <= limit:
            return nominal.copy()
        s = limit / rho
        return _point(sec, sec.d_m * s, sec.e_m * s)

    # -- the step -------------------------------------------------------------------------------------

    def step(self, nominal_tip_m: Array, stamp_s: float, tip_axis: Array | None = None) -> TissueStep:
        """Advance the interaction to the nominal tip of this step (eye frame); returns the actual tip.

        `tip_axis` (the needle's elbow→tip direction) gives the stuck tip a direction to skid in; without
        it the tip only sticks.
        """
        nominal = np.asarray(nominal_tip_m, dtype=float)
        self._tip_axis = tip_axis  # turned into a skid direction only when the tip skids (`_skid_axis`)
        self._skid_m = 0.0
        events: list[TissueEvent] = []
        force = 0.0
        tip = nominal.copy()
        indentation: tuple[int, float, float, float] | None = None
        state = self.state
        if state == "free":
            tip, force = self._from_free(nominal, stamp_s, events)
        elif state in ("contact", "retina_contact"):
            tip, force = self._in_contact(nominal, stamp_s, events)
        elif state == "sliding":
            tip, force = self._sliding(nominal, stamp_s, events)
        elif state == "in_lumen":
            tip, force = self._in_lumen(nominal, stamp_s, events)
        elif state == "lower_wall":
            tip, force = self._on_lower_wall(nominal, stamp_s, events)
        else:  # through
            tip = self._through(nominal)
        contact = self._contact
        if contact is not None and contact.vein is not None and self.state in ("contact", "lower_wall"):
            depth = force / contact.k_tissue
            indentation = (contact.vein, float(contact.point_m[0]), float(contact.point_m[1]), depth)
        self._prev_nominal = nominal
        self._tip = tip
        stuck = self.state in ("contact", "retina_contact")
        side_of = self._vein if self._vein is not None else len(self._veins)
        return TissueStep(tip_m=tip, state=self.state, force_n=force, vein=self._vein, events=tuple(events),
                          indentation=indentation, bow_side=self._bow_sides[side_of],
                          skid_m=self._skid_m if stuck else 0.0)

    def _from_free(self, nominal: Array, stamp_s: float, events: list[TissueEvent]) -> tuple[Array, float]:
        if float(nominal[2]) - self.eye.retina_height_at(nominal[0], nominal[1]) > self._clearance_m:
            self._vein = None  # well above any vein: skip the scene query (the common, cheap case)
            return nominal.copy(), 0.0
        h, vein = self._height(nominal)
        if h >= 0.0:
            self._vein = None
            return nominal.copy(), 0.0
        point = nominal.copy()
        prev = self._prev_nominal
        h_prev = self._height(prev)[0] if prev is not None else 0.0
        if prev is not None and h_prev >= 0.0:  # crossed the surface this step: contact where it crossed
            point = prev + (h_prev / (h_prev - h)) * (nominal - prev)
            z, vein = self.scene.surface_height_m(float(point[0]), float(point[1]))
            point[2] = float(z)
        else:
            # Already below the undeformed surface (just lifted off an indentation, e.g. retracting over a
            # vein's flank): the tissue is still pressed in here, so contact starts at the nominal tip with
            # no stored push — raising the point to the surface would invent a force nobody applied.
            z, vein = self.scene.surface_height_m(float(point[0]), float(point[1]))
        if vein is None:
            self._contact = self._retina_contact(point)
            self.state, self._vein = "retina_contact", None
            events.append(self._event("contact", stamp_s, point, None, 0.0))
            return self._in_contact(nominal, stamp_s, events, fresh=True)
        geo = self._veins[vein]
        sec = geo.section(point)
        events.append(self._event("contact", stamp_s, point, vein, 0.0))
        self._vein = vein
        if abs(sec.d_m) > self.params.slide_off_fraction * sec.radius_m:
            self.state, self._contact = "sliding", None
            return self._sliding(nominal, stamp_s, events)
        rho = max(math.hypot(sec.d_m, sec.e_m), 1e-12)
        normal = (sec.d_m / rho) * sec.lateral + np.array([0.0, 0.0, sec.e_m / rho])
        self._contact = _Contact(point, normal, self.vein_stiffness_n_m[vein], vein)
        self.state = "contact"
        return self._in_contact(nominal, stamp_s, events, fresh=True)

    def _in_contact(self, nominal: Array, stamp_s: float, events: list[TissueEvent],
                    fresh: bool = False) -> tuple[Array, float]:
        contact = self._contact
        assert contact is not None
        # A contact made in this very step is kept for this step: a grazing approach can put the nominal tip
        # below the surface yet on the outer side of the contact plane, and re-testing lift-off here would
        # bounce between free and contact forever (it did: RecursionError, seed 347).
        if not fresh and float((nominal - contact.point_m) @ contact.normal) > 0.0:  # lifted off
            self.state, self._contact, self._vein = "free", None, None
            return self._from_free(nominal, stamp_s, events)
        tip, force, _, drag = self._press(nominal, contact)
        p = self.params
        if contact.vein is None:
            if not contact.damaged and (force > p.retina_damage_force_n or drag > p.retina_drag_limit_m):
                contact.damaged = True
                events.append(self._event("tissue_damage", stamp_s, tip, None, force))
            return tip, force
        geo = self._veins[contact.vein]
        if force >= geo.puncture_force_n:
            self.state = "in_lumen"
            tip = self._clamp_in_lumen(contact.vein, nominal)
            events.append(self._event("puncture", stamp_s, tip, contact.vein, force))
            self._contact = None
        return tip, force

    def _sliding(self, nominal: Array, stamp_s: float, events: list[TissueEvent]) -> tuple[Array, float]:
        vein = self._vein
        assert vein is not None
        h, _ = self._height(nominal)
        if h >= 0.0:
            self.state, self._vein = "free", None
            return nominal.copy(), 0.0
        geo = self._veins[vein]
        sec = geo.section(nominal)
        side = 1.0 if sec.d_m >= 0.0 else -1.0
        d = side * max(abs(sec.d_m), sec.radius_m)
        pushed = nominal + (d - sec.d_m) * sec.lateral
        retina_z = float(self.eye.retina_height_m(pushed[0], pushed[1]))
        if nominal[2] >= retina_z:
            tip = pushed.copy()
            surface_z, _ = self.scene.surface_height_m(float(pushed[0]), float(pushed[1]))
            tip[2] = max(float(nominal[2]), float(surface_z))
            return tip, 0.0
        point = np.array([pushed[0], pushed[1], retina_z])
        self._contact = self._retina_contact(point)
        self.state, self._vein = "retina_contact", None
        events.append(self._event("contact", stamp_s, point, None, 0.0))
        return self._in_contact(nominal, stamp_s, events)

    def _in_lumen(self, nominal: Array, stamp_s: float, events: list[TissueEvent]) -> tuple[Array, float]:
        vein = self._vein
        assert vein is not None
        geo = self._veins[vein]
        sec = geo.section(nominal)
        rho = math.hypot(sec.d_m, sec.e_m)
        if rho <= sec.lumen_m:
            return nominal.copy(), 0.0
        if sec.e_m >= 0.0:
            if rho >= sec.radius_m and sec.e_m >= 0.5 * sec.radius_m:  # pulled back out through the entry
                self.state, self._vein = "free", None
                return self._from_free(nominal, stamp_s, events)
            return self._clamp_in_lumen(vein, nominal), 0.0
        point = _point(sec, sec.d_m * sec.lumen_m / rho, sec.e_m * sec.lumen_m / rho)
        normal = -((sec.d_m / rho) * sec.lateral + np.array([0.0, 0.0, sec.e_m / rho]))
        self._contact = _Contact(point, normal, self.vein_stiffness_n_m[vein], vein)
        self.state = "lower_wall"
        return self._on_lower_wall(nominal, stamp_s, events)

    def _on_lower_wall(self, nominal: Array, stamp_s: float,
                       events: list[TissueEvent]) -> tuple[Array, float]:
        contact = self._contact
        assert contact is not None and contact.vein is not None
        if float((nominal - contact.point_m) @ contact.normal) > 0.0:  # back into the lumen
            self.state, self._contact = "in_lumen", None
            return self._in_lumen(nominal, stamp_s, events)
        tip, force, _, _ = self._press(nominal, contact, skid=False)
        geo = self._veins[contact.vein]
        if force >= self.params.lower_wall_puncture_factor * geo.puncture_force_n:
            self.state, self._contact = "through", None
            tip = nominal.copy()
            events.append(self._event("double_puncture", stamp_s, tip, contact.vein, force))
        return tip, force

    def _through(self, nominal: Array) -> Array:
        vein = self._vein
        assert vein is not None
        geo = self._veins[vein]
        sec = geo.section(nominal)
        rho = math.hypot(sec.d_m, sec.e_m)
        if rho < sec.lumen_m:
            self.state = "in_lumen"
        elif sec.e_m > 0.0 and rho >= sec.radius_m:
            self.state, self._vein = "free", None
        return nominal.copy()

