"""The sample sessions in recordings/ are valid, complete and go through the live planner code."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from plantnbv.common import codec
from plantnbv.common.messages import Frame, NBVGoal, Segmentation
from plantnbv.common.record.reader import iter_messages

REC = Path(__file__).resolve().parents[2] / "recordings"


@pytest.mark.parametrize("name", ["occlusion", "ambiguity"])
def test_sample_recording_holds_a_full_nbv_move(name):
    path = REC / f"{name}.mcap"
    assert path.stat().st_size <= 5 * 1024 * 1024
    with path.open("rb") as f:  # the mcap library's own reader, CRCs checked
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None  # finished properly (footer and summary)
        n_raw = sum(1 for _ in reader.iter_messages(topics=["plantnbv/default/camera/frame"]))
    msgs = {}
    for topic, _log, _pub, data in iter_messages(path):
        if topic.startswith("plantnbv/"):
            msgs.setdefault(topic.rsplit("/", 2)[-2] + "/" + topic.rsplit("/", 1)[-1], []).append(
                codec.decode(data)
            )
    frames = msgs["camera/frame"]
    assert len(frames) == n_raw > 2 and all(isinstance(f, Frame) for f in frames)
    goals = msgs["planner/goal"]
    assert goals and isinstance(goals[0], NBVGoal)
    segs = [s for s in msgs["planner/segmentation"] if isinstance(s, Segmentation)]
    kind = "occlusion" if name == "occlusion" else "ambiguity"
    assert any(r.kind == kind for r in segs[0].regions)
    # the arm moved to the goal and a settled frame from the new view was recorded
    states = msgs["arm/state"]
    assert any(s.status == "reached" and s.goal_seq == goals[0].seq for s in states)
    assert frames[-1].arm_settled and frames[-1].seq > segs[0].frame_seq


def test_the_planner_replans_a_recorded_frame_like_the_live_node():
    """A recorded frame through the planner core gives the region the live planner found."""
    from plantnbv.planner.config import PlannerParams
    from plantnbv.planner.core import Planner

    path = REC / "ambiguity.mcap"
    frames = {}
    first_seg = None
    raw = ["plantnbv/default/camera/frame", "plantnbv/default/planner/segmentation"]
    for _topic, _log, _pub, data in iter_messages(path, topics=raw):
        m = codec.decode(data)
        if isinstance(m, Frame):
            frames[m.seq] = m
        elif isinstance(m, Segmentation) and first_seg is None:
            first_seg = m
    f = frames[first_seg.frame_seq]
    # The sample was recorded before the split on evidence (docs/planner.md), which now splits
    # this pair at once: replay the planner it was recorded with.
    params = PlannerParams().with_overrides({"segmentation.split_on_evidence": False})
    res = Planner(params).plan(f.depth_m, f.flags, f.K, f.T_world_camera, f.distortion)
    assert [r.kind for r in res.regions] == [r.kind for r in first_seg.regions]
    assert len(res.leaves) == len(first_seg.leaves)
    assert res.goal is not None
