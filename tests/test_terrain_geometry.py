"""Box geometry of the terrains (``dominic_newton.terrains.geometry``): footprints, the boxes near a path, and the side
of a box a path took."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dominic_newton.terrains.geometry import BOX_SIDES, box_footprints, boxes_near, classify_box_side, side_counts


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_classify_box_side_both_directions(direction):
    box_c, box_s = np.zeros(2), 1.4
    start, target = np.array([-2.0 * direction, 0.0]), np.array([2.0 * direction, 0.0])
    s = np.linspace(0.0, 1.0, 200)[:, None]
    straight = start + s * (target - start)
    # A detour through y = +1.2 (outside the box's half width 0.7).
    up = straight + np.array([0.0, 1.2]) * np.sin(np.pi * s)
    down = straight - np.array([0.0, 1.2]) * np.sin(np.pi * s)
    assert classify_box_side(straight, box_c, box_s, start, target) == "over"
    # Facing +x, +y is on the left; facing -x, +y is on the right.
    assert classify_box_side(up, box_c, box_s, start, target) == ("left" if direction > 0 else "right")
    assert classify_box_side(down, box_c, box_s, start, target) == ("right" if direction > 0 else "left")
    # Stops in front of the box: never crosses its centre line.
    assert classify_box_side(straight[:50], box_c, box_s, start, target) == "none"


def test_classify_box_side_edges():
    start, target = np.array([-2.0, 0.0]), np.array([2.0, 0.0])
    # Grazing just outside the footprint at y = 0.71 > 0.7 is a detour; at 0.69 it is on the box.
    for y, side in ((0.71, "left"), (0.69, "over"), (-0.71, "right")):
        path = np.array([[-2.0, 0.0], [-1.0, y], [1.0, y], [2.0, 0.0]])
        assert classify_box_side(path, [0, 0], [1.4, 1.4], start, target) == side
    # A margin grows the footprint.
    path = np.array([[-2.0, 0.0], [-1.0, 0.75], [1.0, 0.75], [2.0, 0.0]])
    assert classify_box_side(path, [0, 0], 1.4, start, target, margin=0.1) == "over"
    # Sparse samples that jump over the centre line: the crossing is interpolated (at y = +1 here).
    path = np.array([[-2.0, 0.0], [-1.0, 1.0], [1.0, 1.0], [2.0, 0.0]])
    assert classify_box_side(path, [0, 0], 1.4, start, target) == "left"
    # A box rotated by 45 deg reaches sqrt(2) * 0.7 = 0.99 along y: a path at y = 0.9 touches it.
    path = np.array([[-2.0, 0.0], [-0.5, 0.9], [0.0, 0.9], [0.5, 0.9], [2.0, 0.0]])
    assert classify_box_side(path, [0, 0], 1.4, start, target) == "left"
    assert classify_box_side(path, [0, 0], 1.4, start, target, box_yaw=np.pi / 4) == "over"
    # Diagonal travel: start (-2, -2) -> target (2, 2); passing through (1, -1) is to the right.
    path = np.array([[-2.0, -2.0], [1.0, -1.0], [2.0, 2.0]])
    assert classify_box_side(path, [0, 0], 1.4, [-2, -2], [2, 2]) == "right"
    with pytest.raises(ValueError, match="target must differ"):
        classify_box_side(path, [0, 0], 1.4, [1, 1], [1, 1])
    with pytest.raises(ValueError, match="box_size"):
        classify_box_side(path, [0, 0], -1.0, start, target)
    with pytest.raises(ValueError, match="xy"):
        classify_box_side(np.zeros((3, 3)), [0, 0], 1.4, start, target)


def test_box_footprints_rotate_about_the_centre():
    corners = box_footprints([[1.0, 2.0, 0.1, 2.0, 1.0, 0.2, np.pi / 2]])[0]
    # A 2 x 1 box turned by 90 deg spans 1 along x and 2 along y around (1, 2).
    np.testing.assert_allclose(corners.min(0), [0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(corners.max(0), [1.5, 3.0], atol=1e-12)
    np.testing.assert_allclose(box_footprints([[0, 0, 0, 1, 1, 1]]), box_footprints([[0, 0, 0, 1, 1, 1, 0]]))


@settings(max_examples=60, deadline=None)
@given(
    bulge=st.floats(-2.0, 2.0).filter(lambda b: abs(b) > 0.8 or abs(b) < 0.6),
    theta=st.floats(-np.pi, np.pi),
    center=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    half_travel=st.floats(1.2, 3.0),
)
def test_classify_box_side_is_invariant_to_rotation_and_mirrors(bulge, theta, center, half_travel):
    """A detour at lateral offset `bulge` (left of the travel direction when > 0) all along a 1.4 m box whose axes
    follow the travel direction (|bulge| > 0.8 clears it, < 0.6 runs over it), the scene rotated by theta."""
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    corners = np.array([[-half_travel, 0.0], [-0.9, bulge], [0.9, bulge], [half_travel, 0.0]])
    u = np.linspace(0.0, 3.0, 150)
    local = np.stack([np.interp(u, np.arange(4), corners[:, k]) for k in range(2)], axis=1)
    xy = local @ rot.T + center
    start, target = np.array([-half_travel, 0.0]) @ rot.T + center, np.array([half_travel, 0.0]) @ rot.T + center
    side = classify_box_side(xy, center, 1.4, start, target, box_yaw=theta)
    expected = "over" if abs(bulge) < 0.6 else ("left" if bulge > 0 else "right")
    assert side == expected
    # Mirroring the path across the travel axis swaps left and right; reversing the travel keeps the world side
    # but swaps left and right relative to the new direction.
    mirrored = (local * [1.0, -1.0]) @ rot.T + center
    swap = {"left": "right", "right": "left", "over": "over"}
    assert classify_box_side(mirrored, center, 1.4, start, target, box_yaw=theta) == swap[expected]
    assert classify_box_side(xy[::-1], center, 1.4, target, start, box_yaw=theta) == swap[expected]


def test_boxes_near_a_path():
    boxes = [[0, 0, 0.1, 1.4, 1.4, 0.2, 0], [5, 0, 0.1, 1.0, 1.0, 0.2, 0], [0, 3, 0.1, 2.0, 0.2, 0.2, 0.3]]
    path = np.array([[-2.0, 0.0], [-1.0, 0.0], [1.0, 0.2]])
    # Box 0 lies on the path; box 1 is 4 m from its end (reach 0.71 m + clearance); box 2's centre is 2.97 m from
    # (1, 0.2), its half diagonal 1.005 m: near with a clearance above 1.96 m.
    np.testing.assert_array_equal(boxes_near(boxes, path, clearance=0.5), np.asarray(boxes)[:1])
    np.testing.assert_array_equal(boxes_near(boxes, path, clearance=1.9)[:, 1], [0.0])
    np.testing.assert_array_equal(boxes_near(boxes, path, clearance=2.0)[:, 1], [0.0, 3.0])
    assert boxes_near(np.zeros((0, 7)), path, clearance=0.5).shape == (0, 7)
    assert boxes_near(boxes, np.zeros((0, 2)), clearance=0.5).shape == (0, 7)
    with pytest.raises(ValueError, match="clearance"):
        boxes_near(boxes, path, clearance=-1.0)


def test_side_counts_count_every_outcome_and_name_an_unknown_one():
    assert side_counts(["over", "left", "over", "none"]) == {"over": 2, "left": 1, "right": 0, "none": 1}
    assert list(side_counts([])) == list(BOX_SIDES)
    with pytest.raises(ValueError, match=r"sides\[3\] holds 'up'"):
        side_counts(["over", "up"], name="sides[3]")
