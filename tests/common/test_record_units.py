"""Pure parts of record/replay: schemas, header peek, viewing geometry, writer splitting, scanner."""

from __future__ import annotations

import io
import json
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from helpers import record_synthetic as synthetic
from plantnbv.common import codec
from plantnbv.common.geometry import invert_pose, pixel_rays, rotation_about_axis
from plantnbv.common.messages import BY_SCHEMA, MESSAGE_TYPES, PixelFlag, field_specs
from plantnbv.common.record import viewing
from plantnbv.common.record.errors import McapFormatError
from plantnbv.common.record.keyboard import KeyControl
from plantnbv.common.record.reader import iter_messages
from plantnbv.common.record.recorder import peek_header
from plantnbv.common.record.scan import MessageRec, scan
from plantnbv.common.record.schemas import message_jsonschema
from plantnbv.common.record.writer import ChannelDef, SessionWriter

T0 = 1_700_000_000_000_000_000


def _all_messages():
    rng = np.random.default_rng(3)
    return [
        synthetic.frame(1, T0, rng, size=32),
        synthetic.arm_state(2, T0),
        synthetic.joint_state(3, T0),
        synthetic.joint_command(4, T0),
        synthetic.trajectory(5, T0),
        synthetic.segmentation(6, T0, size=32),
        synthetic.goal(7, T0),
        synthetic.status("edge", 8, T0),
    ]


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.SCHEMA)
def test_jsonschema_lists_every_field(cls):
    doc = json.loads(message_jsonschema(cls.SCHEMA))
    assert doc["title"] == cls.SCHEMA
    assert doc["properties"]["version"] == {"const": cls.VERSION}
    names = [n for n, _, _ in field_specs(cls)]
    assert set(names) <= set(doc["properties"])
    assert {"schema", "version"} <= set(doc["required"])


def test_jsonschema_validates_decoded_bodies():
    jsonschema = pytest.importorskip("jsonschema")
    import msgpack

    for msg in _all_messages():
        body = msgpack.unpackb(codec.encode(msg), raw=False)
        schema = json.loads(message_jsonschema(type(msg).SCHEMA))
        # binary "data" fields are bytes, which JSON Schema calls strings: make them so
        body = json.loads(json.dumps(body, default=lambda b: b.hex()))
        jsonschema.validate(body, schema)
        bad = dict(body, version=99)
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)


def test_peek_header_matches_codec():
    for msg in _all_messages():
        data = codec.encode(msg)
        schema, version, stamp = peek_header(data)
        assert schema == type(msg).SCHEMA and version == type(msg).VERSION
        assert stamp == getattr(msg, "stamp_ns", None)
    assert peek_header(b"\x00\x01garbage") == (None, None, None)
    assert peek_header(b"") == (None, None, None)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1, 1, allow_nan=False), min_size=3, max_size=3).filter(
        lambda v: np.linalg.norm(v) > 1e-3
    ),
    st.floats(-np.pi, np.pi, allow_nan=False),
)
def test_quaternion_round_trip(axis, angle):
    R = rotation_about_axis(np.array(axis), angle)
    x, y, z, w = viewing.quat_xyzw_from_matrix(R)
    # rotation matrix of a unit quaternion (Hamilton convention)
    Rq = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(Rq, R, atol=1e-9)


def test_frame_points_on_pixel_rays_and_flagged():
    f = synthetic.frame(0, T0, np.random.default_rng(0), size=64)
    pts = viewing.frame_points(f)
    ok = np.isfinite(f.depth_m)
    assert len(pts) == int(ok.sum()) < f.width * f.height  # the synthetic hole is left out
    np.testing.assert_array_equal(pts["flags"], f.flags[ok])
    jump = (f.flags[ok] & PixelFlag.JUMP_EDGE) != 0
    assert jump.any() and (~jump).any()
    np.testing.assert_array_equal(pts["jump_edge"].astype(bool), jump)
    rays = pixel_rays(f.K, f.distortion, f.height, f.width)[ok]
    z = pts["z"].astype(np.float64)
    np.testing.assert_allclose(z, f.depth_m[ok], rtol=2**-10)
    np.testing.assert_allclose(pts["x"], rays[:, 0] * z, rtol=2**-10, atol=1e-6)
    exact = viewing.frame_points(f, exact=True)
    np.testing.assert_allclose(
        exact["y"], (rays[:, 1] * f.depth_m[ok]).astype(np.float32), rtol=1e-6, atol=1e-9
    )


def test_tf_chain_composes_to_camera_pose():
    """world→base→flange→camera multiplied out gives the ArmState camera pose."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    b = viewing.ViewBuilder()
    H = np.eye(4)
    H[:3, :3] = rotation_about_axis(np.array([0, 0, 1.0]), 0.3)
    H[:3, 3] = [0.01, 0.02, 0.05]
    B = np.eye(4)
    B[:3, 3] = [0.0, 0.0, 0.1]
    b.learn_status(
        synthetic.status("arm", 0, T0, {"T_flange_camera": H.tolist(), "T_world_base": B.tolist()})
    )
    arm = synthetic.arm_state(0, T0)
    views = [v for v in b.build("default", arm) if v.topic == "/tf"]
    s = viewing.foxglove_schema("FrameTransforms")
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(s.data).file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(s.name))
    msg = cls.FromString(views[0].data)
    chain = {}
    for t in msg.transforms:
        q = t.rotation
        x, y, z, w = q.x, q.y, q.z, q.w
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [t.translation.x, t.translation.y, t.translation.z]
        chain[(t.parent_frame_id, t.child_frame_id)] = T
    base, flange, camera = "default/base", "default/flange", "default/camera"
    assert set(chain) == {("world", base), (base, flange), (flange, camera)}
    T = chain[("world", base)] @ chain[(base, flange)] @ chain[(flange, camera)]
    np.testing.assert_allclose(T, arm.T_world_camera, atol=1e-9)
    np.testing.assert_allclose(chain[(flange, camera)], H, atol=1e-9)
    np.testing.assert_allclose(invert_pose(chain[("world", base)]), invert_pose(B), atol=1e-12)


def _defs():
    return ChannelDef("plantnbv/default/x", "msgpack", "", "", b"", {"key": "plantnbv/default/x"})


def test_writer_splits_by_size_and_duration(tmp_path):
    payload = np.random.default_rng(0).bytes(50_000)
    w = SessionWriter(tmp_path / "s.mcap", chunk_size_bytes=64 * 1024, split_size_bytes=300_000)
    h = w.add_channel(_defs())
    w.add_metadata("plantnbv.session", {"a": "1"})
    for i in range(40):
        w.write(h, T0 + i * 1_000_000, T0, payload + i.to_bytes(2, "little"))
    w.close()
    assert len(w.files) >= 4 and w.files[0].name == "s_000.mcap"
    seen = []
    for p in w.files:
        with open(p, "rb") as f:
            r = make_reader(f, validate_crcs=True)
            assert any(m.name == "plantnbv.session" for m in r.iter_metadata())
            seen += [m.data[-2:] for _, _, m in r.iter_messages()]
    assert seen == [i.to_bytes(2, "little") for i in range(40)]

    w = SessionWriter(tmp_path / "d.mcap", split_duration_s=1.0)
    h = w.add_channel(_defs())
    for i in range(35):  # 3.4 s of log time at 10 Hz → 4 files
        w.write(h, T0 + i * 100_000_000, T0, b"x")
    w.close()
    assert len(w.files) == 4


def test_scanner_skips_corrupt_chunk_and_reads_truncated_tail(tmp_path):
    w = SessionWriter(tmp_path / "c.mcap", chunk_size_bytes=2000, compression="zstd")
    h = w.add_channel(_defs())
    rng = np.random.default_rng(1)
    for i in range(200):
        w.write(h, T0 + i, T0 + i, i.to_bytes(4, "little") + rng.bytes(100))
    w.close()
    raw = bytearray((tmp_path / "c.mcap").read_bytes())
    # corrupt the middle of the file (inside some chunk's compressed data)
    mid = len(raw) // 2
    raw[mid : mid + 16] = b"\xff" * 16
    (tmp_path / "bad.mcap").write_bytes(bytes(raw))
    warnings: list[str] = []
    got = [
        int.from_bytes(d[:4], "little")
        for _, _, _, d in iter_messages(tmp_path / "bad.mcap", warn=warnings.append)
    ]
    assert warnings and any("skipped" in w for w in warnings)
    assert 100 < len(got) < 200 and got == sorted(got) and got[0] == 0 and got[-1] == 199
    # truncated in the middle of the last chunks: a prefix comes back, no exception
    cut = bytes((tmp_path / "c.mcap").read_bytes())[: int(len(raw) * 0.6)]
    (tmp_path / "cut.mcap").write_bytes(cut)
    warnings.clear()
    got = [
        int.from_bytes(d[:4], "little")
        for _, _, _, d in iter_messages(tmp_path / "cut.mcap", warn=warnings.append)
    ]
    assert got == list(range(len(got))) and 50 < len(got) < 200
    assert any("truncated" in w for w in warnings)


def test_scanner_recovers_messages_from_a_truncated_chunk(tmp_path):
    """The complete messages at the start of a half-written chunk are still read."""
    w = SessionWriter(tmp_path / "one.mcap", chunk_size_bytes=10_000_000, compression="zstd")
    h = w.add_channel(_defs())
    rng = np.random.default_rng(2)
    for i in range(100):  # incompressible, > one 128 KiB zstd block in all
        w.write(h, T0 + i, T0 + i, i.to_bytes(4, "little") + rng.bytes(5000))
    w.close()
    data = (tmp_path / "one.mcap").read_bytes()
    # find the chunk record and cut into its compressed payload
    recs = list(scan(io.BytesIO(data)))
    assert sum(isinstance(r, MessageRec) for r in recs) == 100
    cut = data[: int(len(data) * 0.5)]
    got = [r for r in scan(io.BytesIO(cut)) if isinstance(r, MessageRec)]
    assert 0 < len(got) < 100
    assert [int.from_bytes(r.data[:4], "little") for r in got] == list(range(len(got)))


def test_not_mcap_is_a_clear_error(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"PK\x03\x04 this is a zip, not an mcap")
    with pytest.raises(McapFormatError, match="not an MCAP file"):
        list(iter_messages(p))
    with pytest.raises(McapFormatError, match="cannot open"):
        list(iter_messages(tmp_path / "missing.mcap"))


def test_keyboard_pause_step_quit():
    kc = KeyControl()
    stop = threading.Event()
    assert kc.gate(stop) < 0.05  # running: no wait
    kc.press(" ")
    assert kc.paused
    kc.press("s")
    assert kc.gate(stop) < 0.05  # one step allowed
    t = threading.Timer(0.3, kc.press, args=(" ",))
    t.start()
    assert kc.gate(stop) >= 0.25  # paused until resumed
    assert not kc.paused
    kc.press("q")
    assert kc.quit


def test_every_schema_known():
    for msg in _all_messages():
        assert type(msg).SCHEMA in BY_SCHEMA
