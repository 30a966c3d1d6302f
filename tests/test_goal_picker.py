"""The pixel-only goal picker: vessel direction and the preference for veins along the needle's approach."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from rvc_bt.errors import UsageError
from rvc_bt.executive.goal_picker import pick_goal, vein_direction, vessel_mask


def retina_with(lines: list[tuple[tuple[int, int], tuple[int, int], int]]) -> np.ndarray:
    """A bright orange fundus with dark vessels drawn as thick lines ((u0, v0), (u1, v1), width px)."""
    image = np.full((480, 640, 3), (60, 110, 190), np.uint8)
    for a, b, width in lines:
        cv2.line(image, a, b, (30, 40, 90), width, cv2.LINE_AA)
    return cv2.GaussianBlur(image, (5, 5), 1.0)


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 75.0, 120.0])
def test_vein_direction_follows_a_straight_vessel(angle_deg: float) -> None:
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    a = (int(320 - 200 * c), int(240 - 200 * s))
    b = (int(320 + 200 * c), int(240 + 200 * s))
    mask = vessel_mask(retina_with([(a, b, 12)]))
    along = vein_direction(mask)[240, 320]
    diff = abs(((along - math.radians(angle_deg)) + math.pi / 2) % math.pi - math.pi / 2)
    assert math.degrees(diff) < 5.0


def test_prefers_the_vein_running_along_the_approach_over_a_wider_crossing_one() -> None:
    # Needle comes from far left (the trocar's pixel is off the image); a wide vertical vein and a thinner
    # horizontal one are both in reach of the tip.
    image = retina_with([((400, 60), (400, 420), 16), ((200, 330), (600, 330), 10)])
    tip = (330.0, 260.0)
    u, v = pick_goal(image, tip)
    assert abs(u - 400) <= 3  # without the approach, the widest vein wins
    u, v = pick_goal(image, tip, approach_from_uv_px=(-700.0, 240.0))
    assert abs(v - 330) <= 3 and abs(u - 400) > 8  # the horizontal vein, not the crossing


def test_falls_back_to_a_crossing_vein_when_no_aligned_one_is_in_reach() -> None:
    image = retina_with([((400, 60), (400, 420), 14)])
    u, _ = pick_goal(image, (330.0, 240.0), approach_from_uv_px=(-700.0, 240.0))
    assert abs(u - 400) <= 3


def test_no_vein_at_all_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match="no vein"):
        pick_goal(np.full((480, 640, 3), 128, np.uint8), (320.0, 240.0))


def test_avoids_a_crossing_where_the_mask_is_widest() -> None:
    # Two 12 px veins cross at (400, 250): the vessel mask is widest there, so its distance-transform
    # maximum (once the goal) sits between the vessels. The goal must lie on one vein, away from the crossing.
    image = retina_with([((200, 180), (600, 320), 12), ((200, 320), (600, 180), 12)])
    u, v = pick_goal(image, (330.0, 250.0), approach_from_uv_px=(-700.0, 250.0))
    assert math.hypot(u - 400, v - 250) > 24
    on_first = abs((v - 180) - (u - 200) * 140 / 400) / math.hypot(1, 140 / 400)
    on_second = abs((v - 320) + (u - 200) * 140 / 400) / math.hypot(1, 140 / 400)
    assert min(on_first, on_second) <= 2.0  # on a centreline


def test_avoids_two_veins_merged_side_by_side() -> None:
    # Two parallel 12 px veins 10 px apart merge into a 22 px band (a point between them is on neither); a
    # single vein of the same width lies elsewhere in reach.
    image = retina_with([((150, 200), (600, 200), 12), ((150, 210), (600, 210), 12), ((150, 320), (600, 320), 12)])
    _, v = pick_goal(image, (300.0, 260.0), approach_from_uv_px=(-700.0, 260.0))
    assert abs(v - 320) <= 2


def test_avoids_a_narrow_angle_branching() -> None:
    # A vein forks at (400, 250) into two branches 12° apart: just past the fork they still touch, the mask
    # widens and stays coherent. The goal must be on a single vessel, away from the fork.
    image = retina_with([((150, 250), (400, 250), 12), ((400, 250), (620, 230), 12), ((400, 250), (620, 276), 12)])
    u, v = pick_goal(image, (330.0, 300.0), approach_from_uv_px=(-700.0, 250.0))
    assert not (410 <= u <= 460), (u, v)  # not where the branches overlap (the band is wider than one vein)


def test_a_vein_beyond_the_reach_is_still_chosen_when_it_is_the_only_one() -> None:
    # An eye whose veins all run near the edges of the view (seed 30017 of the bench): out of the preferred
    # reach, but a surgeon would still click one, and the robot can get there.
    image = retina_with([((60, 420), (600, 420), 12)])
    _, v = pick_goal(image, (330.0, 200.0), reach_px=180.0, approach_from_uv_px=(-700.0, 240.0))
    assert abs(v - 420) <= 2


def test_an_aligned_vein_beyond_the_reach_beats_a_misaligned_one_near_the_tip() -> None:
    # Bench eyes 50034 and 60163: the only veins in reach ran ~54° across the needle; inserting across a
    # vein skids the tip towards its flank, where the lumen is shallow and the pop hit the lower wall
    # (double puncture). A vein running along the needle, farther away, is the better target.
    image = retina_with([((380, 120), (520, 380), 12), ((60, 48), (600, 52), 12)])
    u, v = pick_goal(image, (330.0, 250.0), reach_px=180.0, approach_from_uv_px=(-700.0, 250.0))
    assert abs(v - (48 + 4 * (u - 60) / 540)) <= 3, (u, v)  # on the horizontal vein, ~200 px away
