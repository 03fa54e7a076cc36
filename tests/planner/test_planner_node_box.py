"""The planner node lays its volume over the edge's world-frame plant box."""

import numpy as np

from plantnbv.planner.node import world_box_of


def test_world_box_from_filter_params():
    box = world_box_of({"box_min_m": [0.3, -0.2, 0.0], "box_max_m": [0.8, 0.2, 0.5]})
    assert box is not None
    np.testing.assert_allclose(box, [[0.3, -0.2, 0.0], [0.8, 0.2, 0.5]])


def test_no_world_box_without_one_or_in_the_camera_frame_or_when_malformed():
    assert world_box_of({}) is None
    cam = {"box_min_m": [0, 0, 0], "box_max_m": [1, 1, 1], "box_frame": "camera"}
    assert world_box_of(cam) is None
    assert world_box_of({"box_min_m": [0, 0, 0], "box_max_m": [1, 1, float("nan")]}) is None
    assert world_box_of({"box_min_m": [1, 0, 0], "box_max_m": [0, 1, 1]}) is None
    assert world_box_of({"box_min_m": [0, 0], "box_max_m": [1, 1]}) is None
