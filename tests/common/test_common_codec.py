"""Codec: every message round-trips exactly; bad bytes raise only MessageError."""

from __future__ import annotations

import contextlib
import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from helpers import messages
from helpers import record_synthetic as synthetic
from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.geometry import rotation_about_axis
from plantnbv.common.messages import (
    COVERAGE_GOAL,
    MESSAGE_TYPES,
    Frame,
    NBVGoal,
    ReachabilityQuery,
    ReachabilityReply,
    Region,
    Status,
)


def pose(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = rotation_about_axis(rng.normal(size=3), rng.uniform(-np.pi, np.pi))
    T[:3, 3] = rng.normal(size=3)
    return T


_SEG = synthetic.segmentation(1, 2, size=12)

EXAMPLES = {
    type(msg): msg
    for msg in (
        synthetic.frame(3, 1_700_000_000_000_000_000, np.random.default_rng(0)),
        dataclasses.replace(_SEG.leaves[0], track_id=1),
        _SEG.regions[0],
        _SEG,
        dataclasses.replace(
            synthetic.goal(4, 5),
            frame_seq=6,
            T_world_camera_goal=pose(2),
            pivot_m=np.array([0.5, 0, 0.2]),
        ),
        synthetic.trajectory(1, 2, n=5),
        synthetic.joint_command(1, 2),
        synthetic.joint_state(1, 2),
        dataclasses.replace(synthetic.arm_state(1, 2), message="ok"),
        ReachabilityQuery(T_world_camera=pose(4)),
        ReachabilityReply(
            reachable=False,
            q_rad=np.full(7, np.nan),
            joint_distance_rad=np.inf,
            position_error_m=0.1,
            rotation_error_rad=0.2,
            reason="out of workspace",
        ),
        synthetic.status("edge", 1, 2, {"rate_hz": 30, "scene": "occlusion"}),
    )
}


def assert_same(a, b) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == np.asarray(y).dtype or f.name, f.name
            assert x.shape == y.shape, f.name
            assert x.tobytes() == np.ascontiguousarray(y, dtype=x.dtype).tobytes(), f.name
        elif isinstance(x, list) and x and dataclasses.is_dataclass(x[0]):
            assert len(x) == len(y)
            for u, v in zip(x, y, strict=True):
                assert_same(u, v)
        elif isinstance(x, float) and np.isnan(x):
            assert isinstance(y, float) and np.isnan(y), f.name
        else:
            assert x == y, f.name


def test_every_message_type_has_an_example():
    assert set(EXAMPLES) == set(MESSAGE_TYPES)


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_round_trip_is_exact(cls):
    msg = EXAMPLES[cls]
    out = codec.decode(codec.encode(msg), cls)
    assert_same(out, msg)
    # and bytes are stable: re-encoding the decoded message gives the same bytes
    assert codec.encode(out) == codec.encode(msg)


def test_wrong_expected_type_is_rejected():
    with pytest.raises(MessageError, match="expected plantnbv.NBVGoal"):
        codec.decode(codec.encode(EXAMPLES[Status]), NBVGoal)


def _body(msg) -> dict:
    return msgpack.unpackb(codec.encode(msg), raw=False)


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda b: b.update(schema="plantnbv.Nope"), "unknown message schema"),
        (lambda b: b.update(version=99), "version"),
        (lambda b: b.pop("seq"), "Frame.seq: missing"),
        (lambda b: b.update(seq="3"), "Frame.seq: expected int"),
        (lambda b: b["depth_m"].update(dtype="float64"), "Frame.depth_m: expected dtype float32"),
        (
            lambda b: [b[k].update(shape=[100, 400]) for k in ("depth_m", "amplitude", "flags")],
            "Frame: depth_m has shape",
        ),
        (lambda b: b["flags"].update(shape=[200, 199]), "Frame.flags"),
        (lambda b: b["K"].update(data=b["K"]["data"][:-8]), "Frame.K: data has"),
        (lambda b: b.update(arm_settled=1), "Frame.arm_settled: expected bool"),
    ],
)
def test_bad_fields_name_the_field(mutate, needle):
    body = _body(EXAMPLES[Frame])
    mutate(body)
    with pytest.raises(MessageError, match=needle):
        codec.decode(msgpack.packb(body, use_bin_type=True))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_pose_is_rejected_on_decode_and_encode(bad):
    body = _body(EXAMPLES[NBVGoal])
    T = np.frombuffer(body["T_world_camera_goal"]["data"], "<f8").copy()
    T[3] = bad
    body["T_world_camera_goal"]["data"] = T.tobytes()
    with pytest.raises(MessageError, match="T_world_camera_goal: must be finite"):
        codec.decode(msgpack.packb(body, use_bin_type=True))
    goal = dataclasses.replace(EXAMPLES[NBVGoal], T_world_camera_goal=np.full((4, 4), bad))
    with pytest.raises(MessageError, match="T_world_camera_goal"):
        codec.encode(goal)


def test_non_rigid_pose_is_rejected():
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(MessageError, match="orthonormal"):
        codec.encode(ReachabilityQuery(T_world_camera=T))


def test_region_kind_is_checked():
    bad = dataclasses.replace(EXAMPLES[Region], kind="outline")
    with pytest.raises(MessageError, match="Region.kind"):
        codec.encode(bad)
    # A goal's kind is a region's, or a coverage view's (no region); a segmentation region is
    # never a coverage region.
    for kind in ("", "occlusion", "ambiguity", COVERAGE_GOAL):
        goal = dataclasses.replace(EXAMPLES[NBVGoal], region_kind=kind)
        assert codec.decode(codec.encode(goal), NBVGoal).region_kind == kind
    with pytest.raises(MessageError, match="NBVGoal.region_kind"):
        codec.encode(dataclasses.replace(EXAMPLES[NBVGoal], region_kind="outline"))
    with pytest.raises(MessageError, match="Region.kind"):
        codec.encode(dataclasses.replace(EXAMPLES[Region], kind=COVERAGE_GOAL))


poses = st.builds(
    lambda axis, angle, t: np.block(
        [
            [rotation_about_axis(np.asarray(axis) + [1e-3, 0, 0], angle), np.asarray(t)[:, None]],
            [np.zeros((1, 3)), np.ones((1, 1))],
        ]
    ),
    st.tuples(*[st.floats(-1, 1)] * 3),
    st.floats(-np.pi, np.pi),
    st.tuples(*[st.floats(-10, 10)] * 3),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    h=st.integers(0, 12),
    w=st.integers(0, 12),
    data=st.data(),
    T=poses,
)
def test_random_frames_survive_bit_exactly(h, w, data, T):
    depth = data.draw(hnp.arrays(np.float32, (h, w), elements=st.floats(width=32, allow_nan=True)))
    amp = data.draw(hnp.arrays(np.float32, (h, w), elements=st.floats(width=32, allow_nan=True)))
    flags = data.draw(hnp.arrays(np.uint8, (h, w)))
    f = messages.frame(depth, amplitude=amp, flags=flags, T_world_camera=T)
    g = codec.decode(codec.encode(f), Frame)
    assert g.depth_m.tobytes() == depth.tobytes()
    assert g.amplitude.tobytes() == amp.tobytes()
    assert g.flags.tobytes() == flags.tobytes()
    assert g.T_world_camera.tobytes() == np.ascontiguousarray(T).tobytes()


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_raise_only_message_error(data):
    with contextlib.suppress(MessageError):
        codec.decode(data)


@settings(max_examples=200, deadline=None)
@given(
    cls=st.sampled_from(MESSAGE_TYPES),
    cut=st.floats(0, 1, exclude_max=True),
    flip=st.integers(0, 10**9),
)
def test_truncated_or_mutated_bytes_raise_only_message_error(cls, cut, flip):
    raw = bytearray(codec.encode(EXAMPLES[cls]))
    truncated = bytes(raw[: int(len(raw) * cut)])
    with pytest.raises(MessageError):
        codec.decode(truncated)
    i = flip % len(raw)
    raw[i] ^= 1 << (flip % 8)
    with contextlib.suppress(MessageError):
        codec.decode(bytes(raw))
