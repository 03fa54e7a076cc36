"""Generate docs/wire.md from the message and key definitions (``python -m plantnbv.common.wire_doc``).

The document is generated so that it can never drift from the code; a test checks that the
committed file equals the generated one.
"""

from __future__ import annotations

import dataclasses
import sys

from plantnbv.common.keys import Keys
from plantnbv.common.messages import MESSAGE_TYPES, PixelFlag, Spec, field_specs

KEY_TABLE = [
    ("frame", "Frame", "edge", "planner, recorder", "30 Hz (camera rate)"),
    ("segmentation", "Segmentation", "planner", "recorder, viewers", "per planned frame"),
    ("goal", "NBVGoal", "planner", "arm bridge, recorder", "per NBV decision"),
    ("arm_trajectory", "JointTrajectory", "arm bridge", "recorder, viewers", "per goal"),
    (
        "arm_command",
        "JointCommand",
        "arm bridge",
        "arm driver (wam-sim)",
        "≥ 100 Hz while driving a remote arm",
    ),
    ("joint_state", "JointState", "arm driver (wam-sim)", "arm bridge", "≥ 100 Hz"),
    ("arm_state", "ArmState", "arm bridge", "edge, planner, recorder", "≥ 100 Hz"),
]


class _PlaceholderKeys:
    """Keys with ``<cell>`` and ``<node>`` placeholders, for the document."""

    def __getattr__(self, name: str):
        value = getattr(Keys("CELL"), name)
        if callable(value):
            return lambda node: value(node).replace("CELL", "<cell>").replace("NODE", "<node>")
        return value.replace("CELL", "<cell>")


def _type(spec: Spec) -> str:
    if spec.kind in ("array", "pose"):
        shape = "×".join(str(s) for s in spec.shape or ())
        extra = ", finite" if spec.finite else ""
        extra += ", rigid 4×4" if spec.kind == "pose" else ""
        return f"array {spec.dtype} [{shape}]{extra}"
    if spec.kind == "list":
        return f"list of {spec.item.__name__ if spec.item else spec.item_kind}"
    if spec.kind == "str" and spec.choices:
        return "str: " + " \\| ".join(spec.choices)
    return {"dict": "map (str → msgpack value)"}.get(spec.kind, spec.kind)


#: node -> (counter, what it counts), as the nodes count them; the arm bridge's and wam-sim's
#: counters are documented with the bridge (docs/arm_bridge.md)
COUNTERS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    (
        "every node",
        (
            (
                "bad_messages",
                "received samples dropped: undecodable, of another type, or put on "
                "a wildcard key expression over an exact subscription",
            ),
            (
                "wildcard_puts",
                "of those, samples put on a wildcard key expression (`plantnbv/**`, "
                "`.../goa$*`) that reached an exact subscription",
            ),
            ("callback_errors", "handler exceptions (logged; the node keeps running)"),
            ("step_errors", "main-loop step exceptions (logged; the node keeps running)"),
        ),
    ),
    (
        "edge",
        (
            ("frames", "frames published"),
            ("fps", "publication rate over the last 2 s [Hz]"),
            ("dropped", "camera ticks missed (the source ran late) plus failed publications"),
            ("bad_input", "camera frames that could not be filtered (skipped)"),
            ("camera_timeouts", "reads with no frame within `read_timeout_s`"),
            ("arm_states", "arm states taken for the pose (in stamp order)"),
            (
                "arm_states_future",
                "arm states refused as stamped beyond now + "
                "`arm_state_max_future_s` (clock skew allowance, 0.5 s)",
            ),
            ("filter_ms", "mean filter time over the last 30 frames [ms]"),
            ("bad_recorded_frames", "replay: damaged Frame messages skipped in the recording"),
        ),
    ),
    (
        "planner",
        (
            ("frames", "Frame samples received and decoded (every one, not only those planned)"),
            ("frames_skipped", "frame seqs never received (gaps in the received seqs)"),
            (
                "frames_overwritten",
                "received frames replaced by a newer one before the planner "
                "took them (a planner slower than the camera skips, never queues)",
            ),
            ("frames_planned", "frames planned from"),
            (
                "frames_ignored_moving",
                "frames not planned from: arm not settled, a goal in "
                "flight, or taken before the last goal ended",
            ),
            ("frames_ignored_arm_fault", "frames not planned from while the arm is faulted"),
            ("goals", "goals published"),
            ("goal_resends", "re-sends of an unacknowledged goal"),
            ("views_used", "views the planner has fused"),
            ("plan_time_ms", "time of the last plan [ms]"),
            ("plan_errors", "frames whose plan raised (a null goal, reason in the message)"),
            ("done", "1 when the stop rule holds"),
        ),
    ),
    (
        "router",
        (
            ("transports", "sessions connected to this router"),
            ("alive_nodes", "plantnbv liveliness tokens seen (all cells)"),
            ("transport_opened", "transport open events since start"),
            ("transport_closed", "transport close events since start"),
        ),
    ),
)


def render() -> str:
    k = _PlaceholderKeys()
    out = [
        "# plantnbv wire protocol",
        "",
        "Generated by `python -m plantnbv.common.wire_doc > docs/wire.md` from",
        "`plantnbv.common.messages` and `plantnbv.common.keys`; do not edit by hand.",
        "",
        "## Transport",
        "",
        "Zenoh 1.x (any language binding). Sessions connect with explicit endpoints",
        "(`tcp/HOST:7447` by default), multicast scouting off. Payloads are msgpack; the Zenoh",
        "encoding is left unset. Publishers of frames use congestion control DROP (a slow",
        "subscriber never slows the camera).",
        "",
        "## Key expressions",
        "",
        "Every key starts with `plantnbv/<cell>/`; `<cell>` (letters, digits, `_`, `-`) lets several",
        "robots share one Zenoh network.",
        "",
        "| key | message | publisher | subscribers | rate |",
        "|---|---|---|---|---|",
    ]
    for attr, msg, pub, subs, rate in KEY_TABLE:
        out.append(f"| `{getattr(k, attr)}` | {msg} | {pub} | {subs} | {rate} |")
    out += [
        f"| `{k.status('NODE')}` | Status | every node | recorder, launch, tests | 1 Hz and on change |",
        f"| `{k.alive('NODE')}` | liveliness token | every node | anyone (`liveliness().get`) | while alive |",
        "",
        f"Queryable `{k.reachable}` (served by the arm bridge): the query payload is a",
        "ReachabilityQuery, the single reply a ReachabilityReply on the same key.",
        f"Queryable `{k.arm_clear_fault}` (served by the arm bridge; operator only): clears the",
        "arm's latched fault, any payload; the reply is a Status (`ok` and what was cleared, or",
        f"`error` and why not). Queryable `{k.driver_clear_fault}` (served by a remote arm",
        "driver such as `wam-sim`, asked by the arm bridge): the same for the driver's fault.",
        "",
        "## Message encoding",
        "",
        "A message is a msgpack map with `schema` (str, below), `version` (int) and one entry per",
        "field. Arrays are maps `{dtype: str, shape: [int...], data: bin}` holding the C-order,",
        "little-endian bytes (`dtype` is a numpy name: float32, float64, uint8, uint16). Symbolic",
        "dimensions (H, W, N) must agree within a message. Nested messages (Leaf, Region) are maps",
        "of their fields without `schema`/`version`. Receivers ignore unknown keys (senders may add",
        "fields); a missing required field, wrong type, dtype, shape, a non-finite value where",
        "finite is required, or a pose that is not rigid makes the message invalid: receivers count",
        "it in their Status `bad_messages` counter and drop it.",
        "",
        "Frames: camera optical frame (x right, y down, z forward), metres; world = the WAM base.",
        "`T_a_b` is a 4×4 float64 transform mapping points in frame b to frame a. Time: `stamp_ns`,",
        "integer nanoseconds since the Unix epoch, one clock per host.",
        "",
        "### Pixel flags (Frame.flags, uint8 bitmask)",
        "",
        "| bit | name |",
        "|---|---|",
    ]
    for f in PixelFlag:
        out.append(f"| {int(f)} | {f.name} |")
    for cls in MESSAGE_TYPES:
        out += ["", f"### {cls.__name__} — schema `{cls.SCHEMA}`, version {cls.VERSION}", ""]
        doc = (cls.__doc__ or "").strip().splitlines()
        if doc:
            out += [doc[0], ""]
        out += ["| field | type | unit | required | meaning |", "|---|---|---|---|---|"]
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for name, spec, fdoc in field_specs(cls):
            f = fields[name]
            req = (
                "yes"
                if (f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
                else "no"
            )
            out.append(f"| `{name}` | {_type(spec)} | {spec.unit} | {req} | {fdoc} |")
    out += [
        "",
        "## Status counters",
        "",
        "What each node counts in its Status `counters` (numbers; a counter a node has not",
        "counted yet may be absent).",
        "",
        "| node | counter | counts |",
        "|---|---|---|",
    ]
    for node, counters in COUNTERS:
        for name, meaning in counters:
            out.append(f"| {node} | `{name}` | {meaning} |")
    return "\n".join(out) + "\n"


def main() -> None:
    sys.stdout.write(render())


if __name__ == "__main__":
    main()
