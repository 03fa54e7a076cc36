"""The compiled kernels: warmed once, a real plan afterwards compiles nothing new."""

from __future__ import annotations

from plantnbv.planner import kernels
from plantnbv.planner.config import PlannerParams
from plantnbv.planner.core import Planner


def _signatures() -> dict[str, list]:
    return {
        name: list(obj.signatures)
        for name in dir(kernels)
        if hasattr(obj := getattr(kernels, name), "signatures")
    }


def test_warm_compiles_every_kernel_for_the_types_a_plan_passes():
    """A node warms the kernels before it announces itself; if a plan then met a kernel with new
    argument types, it would compile inside the first timed plan (seconds, not milliseconds)."""
    from planner_sim import filters, sim_frame

    kernels.warm()
    before = _signatures()
    # Every kernel compiled (the helpers they call are compiled into them when loaded from the
    # disk cache, so only the entry points hold signatures then).
    public = {n: s for n, s in before.items() if not n.startswith("_")}
    assert len(public) >= 10 and all(public.values()), [n for n, s in public.items() if not s]
    for name, seed in (("plant", 2), ("occlusion", 4), ("ambiguity", 1)):
        scene, rd, r, fl = sim_frame(name, seed)
        planner = Planner(PlannerParams())
        box = scene.plants[0].box_world
        res = planner.plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion, box_world_m=box)
        assert res.goal is not None, res.reason
        r2 = rd.render(res.goal.T_world_camera, seed=seed + 1)
        fl2 = filters.compute_flags(
            r2.depth_m, r2.amplitude, r2.K, r2.distortion, r2.T_world_camera,
            filters.FilterParams(
                box_min_m=tuple(box[0]), box_max_m=tuple(box[1]), threshold_deg=10.0,
                neighbourhood=8,
            ),
            saturated=r2.saturated,
        )  # fmt: skip
        planner.plan(r2.depth_m, fl2, r2.K, r2.T_world_camera, r2.distortion, box_world_m=box)
    after = _signatures()
    new = {n: [s for s in after[n] if s not in before[n]] for n in after}
    assert not any(new.values()), {n: s for n, s in new.items() if s}
