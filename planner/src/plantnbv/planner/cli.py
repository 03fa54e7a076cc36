"""``plantnbv-planner``: the planner node (``run``) and the offline planner (``plan FILE.npz``).

``plantnbv-planner plan FILE.npz --json [--png FIG.png]`` reads an .npz written by
``plantnbv-edge filter`` (keys ``depth_m``, ``amplitude``, ``K``, ``T_world_camera``, ``flags``,
optional ``distortion`` and ``box_world``) and prints one JSON object ``{"leaves": [...],
"regions": [...], "goal": null | {...}, "reason": "..."}`` in the world frame of the file's
``T_world_camera``.

``plantnbv-planner plan F1.npz F2.npz ... --json`` plans the frames in order with one planner
(fused leaf model and volume across the views, each goal counted): the JSON is the last view's,
plus ``fused_leaf_count`` and ``views`` (one summary per file, in order).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from plantnbv.common.cli_util import add_common_args, run_main, setup_logging
from plantnbv.common.frames import FrameError, read_frame_npz
from plantnbv.planner.config import STRATEGIES, PlannerParams
from plantnbv.planner.core import Planner, PlanResult
from plantnbv.planner.errors import PlannerConfigError, PlannerInputError
from plantnbv.planner.node import PlannerNodeConfig


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_overrides(items) -> dict:
    """``--set STAGE.FIELD=VALUE`` items as overrides for :meth:`PlannerParams.with_overrides`
    (each value JSON where it parses, else the text).

    Raises:
        PlannerConfigError: an item without ``=``.
    """
    overrides = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep:
            raise PlannerConfigError(f"--set {item!r} must be stage.field=value")
        overrides[key.strip()] = _parse_value(value.strip())
    return overrides


def _params_from_args(ns: argparse.Namespace) -> PlannerParams:
    params = PlannerParams.load(ns.config) if ns.config else PlannerParams()
    overrides = parse_overrides(ns.set)
    if ns.angle_deg is not None:
        overrides["nbv.angle_deg"] = float(ns.angle_deg)
    if getattr(ns, "max_views", None) is not None:
        overrides["nbv.max_views"] = int(ns.max_views)
    if getattr(ns, "strategy", None) is not None:
        overrides["nbv.strategy"] = ns.strategy
    return params.with_overrides(overrides) if overrides else params


def _add_param_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="FILE",
        help="planner config (TOML/JSON: [segmentation], "
        "[regions], [nbv], [fusion], [volume], [node]; or under [planner])",
    )
    p.add_argument(
        "--angle-deg",
        type=float,
        default=None,
        help="NBV rotation angle: 45 (paper, default) or 10 (incremental)",
    )
    p.add_argument(
        "--strategy",
        choices=STRATEGIES,
        default=None,
        help="next best view: ours (scored by prediction, default), paper45 / incr10 (the "
        "paper's rule at 45° / 10°), rule (the unscored rule of the [nbv] fields)",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="STAGE.FIELD=VALUE",
        help="override any parameter, e.g. --set nbv.sign_rule=paper (repeatable)",
    )


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``plantnbv-edge filter`` .npz; raises PlannerInputError on an unreadable file or
    missing keys."""
    try:
        out = read_frame_npz(path, ("depth_m", "amplitude", "K", "T_world_camera", "flags"))
    except FrameError as exc:
        raise PlannerInputError(str(exc)) from None
    out.setdefault("distortion", None)
    return out


def _vec(v) -> list[float]:
    return [float(x) for x in np.asarray(v).ravel()]


def _finite_or_none(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def result_to_json(res: PlanResult) -> dict:
    """The offline CLI's JSON object (world frame)."""
    goal = None
    if res.goal is not None:
        g = res.goal
        goal = {
            "T_world_camera": [[float(x) for x in row] for row in g.T_world_camera],
            "axis": _vec(g.axis_world),
            "angle_deg": float(np.degrees(g.angle_rad)),
            "pivot_m": _vec(g.pivot_world_m),
            "reason": res.reason,
            "strategy": res.strategy,
            "score": _finite_or_none(res.score),
            "score_terms": {k: _finite_or_none(v) for k, v in res.score_terms.items()},
        }
    return {
        "leaves": [
            {
                "id": int(lf.id),
                "normal": _vec(lf.normal),
                "centroid_m": _vec(lf.centroid_m),
                "area_m2": float(lf.area_m2),
                "n_pixels": int(lf.n_pixels),
            }
            for lf in res.leaves_world
        ],
        "regions": [
            {
                "kind": r.kind,
                "n_points": int(r.n_points),
                "median_point_m": _vec(r.median_point_m),
                "leaf_ids": [int(i) for i in r.leaf_ids],
            }
            for r in res.regions_world
        ],
        "goal": goal,
        "reason": res.reason,
    }


def _view_summary(path: str, res: PlanResult, out: dict) -> dict:
    return {
        "file": str(path),
        "n_leaves": len(out["leaves"]),
        "n_regions": len(out["regions"]),
        "goal": out["goal"],
        "reason": res.reason,
    }


def cmd_plan(ns: argparse.Namespace) -> int:
    params = _params_from_args(ns)
    files = list(ns.file)
    planner = Planner(params)
    rows, views = [], []
    out: dict = {}
    for path in files:
        d = load_npz(path)
        box = d.get("box_world")
        res = planner.plan(
            d["depth_m"],
            d["flags"],
            d["K"],
            d["T_world_camera"],
            d["distortion"],
            box_world_m=None if box is None else np.asarray(box, dtype=np.float64).reshape(2, 3),
        )
        out = result_to_json(res)
        views.append(_view_summary(path, res, out))
        if ns.png:
            from plantnbv.planner.figures import FigureRow

            rows.append(
                FigureRow(
                    d["amplitude"],
                    d["flags"],
                    res.labels,
                    res.points_m,
                    tuple(res.regions),
                    Path(path).name,
                )
            )
    if len(files) > 1:
        out["fused_leaf_count"] = int(planner.fused.leaf_count)
        out["views"] = views
    if ns.png:
        from plantnbv.planner.figures import save_rows

        save_rows(ns.png, rows)
    if ns.json:
        print(json.dumps(out))
    else:
        if len(files) > 1:
            for i, v in enumerate(views):
                print(f"view {i} ({v['file']}): {v['n_leaves']} leaves; {v['reason']}")
            print(f"{out['fused_leaf_count']} fused leaves over {len(files)} views")
        else:
            print(f"{len(out['leaves'])} leaves, {len(out['regions'])} regions; {out['reason']}")
    return 0


def cmd_run(ns: argparse.Namespace) -> int:
    from plantnbv.common.session import SessionConfig
    from plantnbv.planner.node import PlannerNode

    setup_logging(ns.log_level)
    params = _params_from_args(ns)
    node_cfg = PlannerNodeConfig()
    if ns.config:
        from plantnbv.common.cli_util import load_config_file

        data = load_config_file(ns.config)
        data = data.get("planner", data) if isinstance(data.get("planner"), dict) else data
        if isinstance(data.get("node"), dict):
            try:
                node_cfg = PlannerNodeConfig(**data["node"])
            except TypeError as exc:
                raise PlannerConfigError(f"bad [node] table: {exc}") from exc
    if ns.stop_when_done:
        node_cfg = PlannerNodeConfig(**{**node_cfg.__dict__, "stop_when_done": True})
    from plantnbv.common.ros2.mirror import mirrored

    node = PlannerNode(SessionConfig.from_args(ns), params, node_cfg, cell=ns.cell)
    try:
        with mirrored(ns.ros2, node.session, ns.cell, "planner", ["planner"]):
            node.run()
    finally:
        node.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="plantnbv-planner",
        description="Planar leaf segmentation, jump-edge regions and the paper's next best view.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the planner node (frames in, goals out)")
    _add_param_args(run)
    run.add_argument("--max-views", type=int, default=None, help="view budget per plant")
    run.add_argument("--stop-when-done", action="store_true", help="exit when the stop rule holds")
    from plantnbv.common.ros2.mirror import ROS2_HELP

    run.add_argument("--ros2", action="store_true", help=ROS2_HELP)
    add_common_args(run)
    run.set_defaults(func=cmd_run)
    plan = sub.add_parser(
        "plan",
        help="plan from one .npz written by plantnbv-edge filter, or from several in order "
        "(one planner: fusion and volume across the views)",
    )
    plan.add_argument("file", metavar="FILE.npz", nargs="+")
    plan.add_argument("--json", action="store_true", help="print one JSON object")
    plan.add_argument("--png", metavar="FIG.png", help="write the figure panels")
    _add_param_args(plan)
    plan.set_defaults(func=cmd_plan)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``plantnbv-planner`` console script."""
    ns = build_parser().parse_args(argv)
    return run_main(ns.func, ns)


if __name__ == "__main__":
    sys.exit(main())
