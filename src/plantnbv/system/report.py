"""The evaluation report: markdown tables, goal verdicts and matplotlib plots (docs/evaluation.md).

Everything here is computed from the score rows of :mod:`plantnbv.system.evaluate`; nothing is
typed in by hand, so the report says what the last run measured.
"""

from __future__ import annotations

import collections
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from plantnbv.system import scoring
from plantnbv.system.strategies import STRATEGY_NAMES, all_strategies

ORDER = STRATEGY_NAMES
TITLES = {name: st.title for name, st in all_strategies().items()}
TARGET_GAP_SHARE = 0.6  # ours must close this share of the gap from random45 to best_of_n
LOOP_COVERAGE_GAIN = 0.25  # after the loop, ours covers this much more (relative) than random45
AMBIGUITY_ALL = 0.97  # resolved within 3 views: share of all ambiguity scenes
AMBIGUITY_MERGED = 0.95  # ... and of those merged at the start view
COUNT_REL_ERROR = 0.10  # fused leaf count within this of the truth (median, plant scenes)


def _f(x, fmt="{:.2f}") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return fmt.format(x)


def _pct(x) -> str:
    return _f(100 * x if x is not None and math.isfinite(x) else math.nan, "{:.0f} %")


def _strategies(summ, kind) -> list[str]:
    present = [s for (k, s) in summ if k == kind]
    return [s for s in ORDER if s in present] + sorted(set(present) - set(ORDER))


def _table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


# (key, column title, formatter, higher is better?)
_TARGET_REVEALED = ("target_revealed_1_cm2_median", "target revealed, 1st move [cm²] (median)", "{:.2f}", True)  # fmt: skip
_COVERAGE_1 = ("coverage_added_1_median", "coverage added, 1st move (median)", "pct1", True)
_COVERAGE_END = ("coverage_end_median", "coverage after the loop (median)", "pct", True)
_COUNT = ("count_error", "count error", "{:.2f}", False)
_SBD = ("sbd", "SBD", "{:.3f}", True)
_POSE = [
    ("normal_err_deg", "normal err [°]", "{:.1f}", False),
    ("centroid_err_mm", "centroid err [mm]", "{:.1f}", False),
]
_COST = [
    ("views", "views", "{:.2f}", False),
    ("joint_travel_rad", "joint travel [rad]", "{:.2f}", False),
]
# The leaf-model columns that end the targeted kinds' tables: count, SBD, pose, cost.
_LEAF_MODEL = [_COUNT, _SBD, *_POSE, *_COST]
COLUMNS = {
    "plant": [
        ("coverage_0_median", "coverage at start (median)", "pct", None),
        _COVERAGE_1,
        ("coverage_added_per_move_median", "coverage added per move (median)", "pct1", True),
        _COVERAGE_END,
        _TARGET_REVEALED,
        ("count_rel_error_median", "rel. count error (median)", "pct", False),
        ("leaves_true", "observable leaves", "{:.1f}", None),
        ("leaves_model", "fused leaves", "{:.1f}", None),
        _SBD,
        *_COST,
    ],
    "occlusion": [
        _TARGET_REVEALED,
        ("target_gain_abs_1_cm2", "target area gain, 1 move [cm²]", "{:.2f}", True),
        ("target_gain_abs_cm2", "target area gain, loop [cm²]", "{:.2f}", True),
        ("target_gain_1_median", "rel. gain 1 move (median)", "pct", True),
        ("target_share_end", "target seen at end", "pct", True),
        *_LEAF_MODEL,
    ],
    "ambiguity": [
        ("resolved_0", "resolved at start", "pct", True),
        ("resolved_1", "≤ 1 move", "pct", True),
        ("resolved_2", "≤ 2 moves", "pct", True),
        ("resolved_3", "≤ 3 moves", "pct", True),
        ("merged_at_start", "merged at start (scenes)", "{:.0f}", None),
        ("resolved_1_given_merged", "of those: ≤ 1 move", "pct", True),
        ("resolved_3_given_merged", "of those: ≤ 3 moves", "pct", True),
        ("target_gain_abs_cm2", "target area gain [cm²]", "{:.2f}", True),
        *_LEAF_MODEL,
    ],
    "random": [
        _COVERAGE_1,
        _COVERAGE_END,
        ("plant_gain_1_median", "plant area gain 1 move (median)", "pct", True),
        ("plant_gain_median", "plant area gain, loop (median)", "pct", True),
        _COUNT,
        ("leaves_true", "observable leaves", "{:.1f}", None),
        _SBD,
        ("abs_dic", "abs DiC (last view)", "{:.2f}", False),
        *_POSE,
        *_COST,
    ],
}


def _fmt(v, fmt):
    if fmt == "pct1":
        return _f(100 * v if v is not None and math.isfinite(v) else math.nan, "{:.1f} %")
    return _pct(v) if fmt == "pct" else _f(v, fmt)


def kind_table(summ, kind: str) -> str:
    cols = COLUMNS[kind]
    header = ["strategy", "runs"] + [c[1] for c in cols] + ["plan [ms/view]"]
    rows = []
    for s in _strategies(summ, kind):
        sm = summ[(kind, s)]
        cells = [f"`{s}`", str(sm.n - sm.errors) + (f" ({sm.errors} failed)" if sm.errors else "")]
        cells += [_fmt(sm.values.get(key), fmt) for key, _, fmt, _ in cols]
        cells.append(_f(sm.values.get("plan_ms"), "{:.1f}"))
        rows.append(cells)
    return _table(header, rows)


def comparisons(summ, a: str, b: str) -> list[tuple[str, str, str, str, bool | None]]:
    """(kind, metric, a's value, b's value, a better?) for every scored metric of every kind."""
    out = []
    for kind, cols in COLUMNS.items():
        if (kind, a) not in summ or (kind, b) not in summ:
            continue
        for key, title, fmt, higher in cols:
            if higher is None or key in ("resolved_0",):
                continue
            va, vb = summ[(kind, a)].values.get(key), summ[(kind, b)].values.get(key)
            if va is None or vb is None or not (math.isfinite(va) and math.isfinite(vb)):
                better = None
            elif key == "views" or key == "joint_travel_rad":
                better = va <= vb
            else:
                better = va > vb if higher else va < vb
            out.append((kind, title, _fmt(va, fmt), _fmt(vb, fmt), better))
    return out


def _verdict_resolved(v_all: float, v_merged: float) -> str:
    """Met for all scenes, and for the stricter reading: the scenes merged at the start view."""
    ok_all = math.isfinite(v_all) and v_all >= 0.95
    ok_merged = math.isfinite(v_merged) and v_merged >= 0.95
    if ok_all and ok_merged:
        return "met"
    if ok_all and not math.isfinite(v_merged):
        return "met for all scenes; none merged at the start view (not measured)"
    if ok_all:
        return "met for all scenes; **not met** for those merged at the start view"
    return "**not met**"


def _val(summ, kind: str, strategy: str, key: str) -> float:
    sm = summ.get((kind, strategy))
    v = sm.values.get(key, math.nan) if sm else math.nan
    return float(v) if v is not None else math.nan


def gap_verdict(ours: float, rnd: float, best: float, share: float = TARGET_GAP_SHARE, fmt=str):
    """``(measured text, verdict)`` of the rule ``ours ≥ rnd + share × (best − rnd)``.

    ``fmt`` formats the threshold in the unit of the values.
    """
    if not all(math.isfinite(x) for x in (ours, rnd, best)):
        return "not measured (a strategy is missing from the runs)", "**not measured**"
    need = rnd + share * (best - rnd)
    closed = (ours - rnd) / (best - rnd) if best > rnd else math.nan
    text = (
        f"need ≥ {fmt(need)}; closes {_pct(closed)} of the gap"
        if best > rnd
        else ("best_of_n does not beat random45 here: no gap to close")
    )
    return text, "met" if ours >= need else "**not met**"


def _family_rows(rows, kind: str, strategy: str, family: str | None) -> list[dict]:
    return [
        r
        for r in rows
        if r.get("scene") == kind
        and r.get("strategy") == strategy
        and "error" not in r
        and (family is None or str(r.get("family") or "") == family)
    ]


def ambiguity_shares(rows, strategy: str, family: str | None = None, views: int = 3):
    """(resolved within ``views`` views among all, among those merged at the start, n, n merged)."""
    rs = [r for r in _family_rows(rows, "ambiguity", strategy, family) if "resolved_0" in r]
    key = f"resolved_{views - 1}"
    merged = [r for r in rs if r.get("resolved_0") is False]
    share = lambda xs: float(np.mean([bool(r.get(key)) for r in xs])) if xs else math.nan  # noqa: E731
    return share(rs), share(merged), len(rs), len(merged)


def done_when_goals(summ, rows, strategy: str = "ours") -> list[list[str]]:
    """The done-when rules of the NBV work, each computed from the runs: [goal, measured, verdict]."""
    out: list[list[str]] = []
    s, r, b = strategy, "random45", "best_of_n"
    for kind, key, what in (
        ("plant", "coverage_added_1_median", "coverage added by a move (1st move, median)"),
        (
            "plant",
            "coverage_added_per_move_median",
            "coverage added per move (every move, median; after the 1st move each strategy "
            "starts from its own view, so this one is not paired)",
        ),
        (
            "plant",
            "target_revealed_1_cm2_median",
            "target leaves' revealed area, 1st move (median)",
        ),
        (
            "occlusion",
            "target_revealed_1_cm2_median",
            "target leaf's revealed area, 1st move (median)",
        ),
    ):
        vo, vr, vb = (_val(summ, kind, x, key) for x in (s, r, b))
        in_cm2 = key.endswith("cm2_median")
        fmt = (lambda x: _f(x) + " cm²") if in_cm2 else (lambda x: _f(100 * x, "{:.2f} %"))
        text, verdict = gap_verdict(vo, vr, vb, fmt=fmt)
        out.append(
            [
                f"`{kind}`: {what}: `{s}` ≥ `{r}` + {TARGET_GAP_SHARE:.0%} × (`{b}` − `{r}`)",
                f"`{s}` {fmt(vo)}, `{r}` {fmt(vr)}, `{b}` {fmt(vb)}; {text}",
                verdict,
            ]
        )
    vo, vr = (
        _val(summ, "plant", s, "coverage_end_median"),
        _val(summ, "plant", r, "coverage_end_median"),
    )
    gain = vo / vr - 1 if math.isfinite(vo) and math.isfinite(vr) and vr > 0 else math.nan
    ci = bootstrap_interval(_paired(rows, "plant", "coverage_end", s, r), _median_ratio_gain)
    out.append(
        [
            f"`plant`: after the loop `{s}` covers ≥ {LOOP_COVERAGE_GAIN:.0%} more than `{r}` "
            "(median coverage, relative)",
            f"`{s}` {_pct(vo)}, `{r}` {_pct(vr)}: "
            f"{_f(100 * gain, '{:+.1f} %') if math.isfinite(gain) else '–'}{_interval_text(*ci)}",
            "**not measured**"
            if not math.isfinite(gain)
            else ("met" if gain >= LOOP_COVERAGE_GAIN else "**not met**"),
        ]
    )
    fams = sorted({str(x.get("family") or "") for x in _family_rows(rows, "ambiguity", s, None)})
    for fam in [None] + [f for f in fams if f]:
        a, m, n, nm = ambiguity_shares(rows, s, fam)
        label = "all families" if fam is None else f"family `{fam}`"
        ok = (
            math.isfinite(a)
            and a >= AMBIGUITY_ALL
            and (nm == 0 or (math.isfinite(m) and m >= AMBIGUITY_MERGED))
        )
        out.append(
            [
                f"`ambiguity` ({label}): resolved within 3 views (start + 2 moves) in "
                f"≥ {AMBIGUITY_ALL:.0%} of the scenes and ≥ {AMBIGUITY_MERGED:.0%} of those merged "
                "at the start view",
                f"{_pct(a)} of {n}; {_pct(m)} of the {nm} merged at the start view",
                "**not measured**" if n == 0 else ("met" if ok else "**not met**"),
            ]
        )
    under = [x for x in rows if x.get("strategy") == s and "error" not in x]
    n_goal = int(sum(int(x.get("goal_clear_observed_under_5cm", 0) or 0) for x in under))
    n_path = int(sum(int(x.get("path_clear_observed_under_5cm", 0) or 0) for x in under))
    n_exec = int(sum(int(x.get("goals_executed", 0) or 0) for x in under))
    mins = [
        x["goal_clear_observed_min_cm"]
        for x in under
        if _finite(x.get("goal_clear_observed_min_cm"))
    ]
    out.append(
        [
            f"no executed goal of `{s}` within 5 cm of observed foliage (every kind)",
            f"{n_goal} of {n_exec} executed goals under 5 cm (closest "
            f"{_f(min(mins) if mins else math.nan, '{:.1f}')} cm); paths passing under 5 cm: {n_path}",
            "**not measured**" if not n_exec else ("met" if n_goal == 0 else "**not met**"),
        ]
    )
    ce = _val(summ, "plant", s, "count_rel_error_median")
    errs = _paired(rows, "plant", "count_rel_error", s, s)  # one strategy: both columns alike
    ci = bootstrap_interval(errs, lambda x: float(np.median(x[:, 0])))
    out.append(
        [
            f"`plant`: fused leaf count within {COUNT_REL_ERROR:.0%} of the truth (median over seeds, `{s}`)",
            f"median relative error {_pct(ce)} (fused {_f(_val(summ, 'plant', s, 'leaves_model'), '{:.1f}')} "
            f"vs {_f(_val(summ, 'plant', s, 'leaves_true'), '{:.1f}')} observable leaves, means)"
            f"{_interval_text(*ci)}",
            "**not measured**"
            if not math.isfinite(ce)
            else ("met" if ce <= COUNT_REL_ERROR else "**not met**"),
        ]
    )
    return out


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def safety_table(summ) -> str:
    """Goal clearance and feasibility per (kind, strategy)."""
    rows = []
    for kind in COLUMNS:
        for s in _strategies(summ, kind):
            v = summ[(kind, s)].values
            if not v.get("goals_proposed_sum"):
                continue
            rows.append(
                [kind, f"`{s}`"]
                + [
                    _f(v.get(f"{k}_sum"), "{:.0f}")
                    for k in (
                        "goals_proposed",
                        "goals_reachable",
                        "goals_refused",
                        "goals_executed",
                    )
                ]
                + [
                    f"{_f(v.get(f'{k}_min_cm_min'), '{:.1f}')} ({_f(v.get(f'{k}_under_5cm_sum'), '{:.0f}')})"
                    for k in (
                        "goal_clear_observed",
                        "path_clear_observed",
                        "goal_clear_foliage",
                        "path_clear_foliage",
                    )
                ]
            )
    header = [
        "scene", "strategy", "asked", "reachable", "refused", "executed",
        "goal ↔ observed: min cm (< 5 cm)", "path ↔ observed", "goal ↔ foliage", "path ↔ foliage",
    ]  # fmt: skip
    return _table(header, rows)


def timing_table(summ) -> str:
    """Wall time of one run (scene built, loop, scores) per kind and strategy, for budgeting."""
    kinds = [k for k in COLUMNS if any(kk == k for kk, _ in summ)]
    strategies = [s for s in ORDER if any((k, s) in summ for k in kinds)]
    rows = []
    for k in kinds:
        cells = [k]
        for s in strategies:
            v = summ[(k, s)].values if (k, s) in summ else {}
            cells.append(f"{_f(v.get('wall_s'), '{:.2f}')} / {_f(v.get('cpu_s'), '{:.2f}')}")
        rows.append(cells)
    return _table(["scene"] + [f"`{s}` wall / CPU [s/run]" for s in strategies], rows)


def goals_section(summ, rows) -> str:
    lines = ["## Goals, and what this run reached", ""]
    table = done_when_goals(summ, rows)
    for s in ("paper45", "ours", "incr10"):
        sm = summ.get(("ambiguity", s))
        if sm:
            v = sm.values.get("resolved_3", math.nan)
            vm = sm.values.get("resolved_3_given_merged", math.nan)
            table.append(
                [
                    f"ambiguity resolved within 3 moves ≥ 95 % — `{s}`",
                    f"{_pct(v)} of all scenes; {_pct(vm)} of the "
                    f"{_f(sm.values.get('merged_at_start'), '{:.0f}')} merged at the start view",
                    _verdict_resolved(v, vm),
                ]
            )
    for ref in ("random45", "orbit"):
        comp = comparisons(summ, "paper45", ref)
        if comp:
            wins = sum(1 for c in comp if c[4])
            total = sum(1 for c in comp if c[4] is not None)
            table.append(
                [
                    f"paper NBV beats `{ref}` on every metric",
                    f"{wins} of {total} metrics",
                    "met" if wins == total and total else "**not met**",
                ]
            )
    for key, what in (
        ("target_gain_abs_1_cm2", "after 1 move"),
        ("target_gain_abs_cm2", "after the loop"),
    ):
        p = summ.get(("occlusion", "paper45"))
        u = summ.get(("occlusion", "best_of_n"))
        if p and u:
            vp, vu = p.values.get(key, math.nan), u.values.get(key, math.nan)
            ratio = vp / vu if vu and math.isfinite(vu) and vu > 0 else math.nan
            table.append(
                [
                    f"paper NBV ≥ 80 % of the upper bound's target area gain ({what})",
                    f"{_f(vp)} / {_f(vu)} cm² = {_pct(ratio)}",
                    "met" if math.isfinite(ratio) and ratio >= 0.8 else "**not met**",
                ]
            )
    per_view = []
    for r in rows:
        if r.get("strategy") == "ours" and "plan_ms" in r:
            arm = r.get("arm_plan_ms")
            per_view.append(
                r["filter_ms"]
                + r["plan_ms"]
                + (arm if arm is not None and math.isfinite(arm) else 0)
            )
    if per_view:
        pv = np.asarray(per_view)
        table.append(
            [
                "loop per view (flags → plan → IK + trajectory) < 50 ms, `ours`, mean per run",
                f"median {np.median(pv):.1f} ms, p95 {np.percentile(pv, 95):.1f} ms",
                "met" if np.percentile(pv, 95) < 50 else "**not met**",
            ]
        )
    lines.append(_table(["goal", "measured", "verdict"], table))
    lines.append("")
    lines.append(
        "The per-view time above is measured inside the evaluation runs (two worker processes "
        "sharing two cores, so it is pessimistic); `bench/bench_loop.py` measures it alone, see "
        "docs/bench/loop.md."
    )
    for ref in ("random45", "orbit"):
        comp = comparisons(summ, "paper45", ref)
        if not comp:
            continue
        lines += ["", f"**`paper45` against `{ref}`**, metric by metric:", ""]
        lines.append(
            _table(
                ["scene", "metric", "paper45", ref, "paper better"],
                [
                    [k, t, va, vb, {True: "yes", False: "**no**", None: "–"}[b]]
                    for k, t, va, vb, b in comp
                ],
            )
        )
    return "\n".join(lines)


def _paired(rows, kind: str, key: str, a: str, b: str) -> np.ndarray:
    """(P, 2) values of ``key`` for ``a`` and ``b`` on the scenes of ``kind`` both ran."""
    by: dict = {}
    for r in rows:
        if r.get("scene") == kind and r.get("strategy") in (a, b) and _finite(r.get(key)):
            by.setdefault((r["seed"], r.get("plant", 0)), {})[r["strategy"]] = float(r[key])
    pairs = [
        (d[a], d[b]) for _, d in sorted(by.items(), key=lambda kv: str(kv[0])) if a in d and b in d
    ]
    return np.array(pairs, dtype=np.float64).reshape(-1, 2)


def bootstrap_interval(
    samples: np.ndarray, statistic, n_resamples: int = 2000, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of a statistic over the scenes.

    Efron & Tibshirani, "An Introduction to the Bootstrap", 1993, ch. 13: the rows (scenes) are
    resampled with replacement, each row kept whole, so paired strategies stay paired.

    Args:
        samples: (P, k) values, one row per scene.
        statistic: function of a (P, k) resample to a float (non-finite results are dropped).
        n_resamples: number of resamples.
        level: coverage of the interval.
        seed: the resampling's seed, so that the report is reproducible.

    Returns:
        ``(low, high)``; ``(nan, nan)`` with fewer than 2 rows.
    """
    x = np.asarray(samples, dtype=np.float64)
    if len(x) < 2:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(n_resamples, len(x)))
    stats = np.array([statistic(x[i]) for i in idx], dtype=np.float64)
    stats = stats[np.isfinite(stats)]
    if not len(stats):
        return math.nan, math.nan
    lo, hi = np.quantile(stats, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def _median_ratio_gain(x: np.ndarray) -> float:
    den = float(np.median(x[:, 1]))
    return float(np.median(x[:, 0])) / den - 1 if den > 0 else math.nan


def _interval_text(lo: float, hi: float) -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return ""
    return f"; 95 % bootstrap interval over the scenes {100 * lo:.1f} … {100 * hi:.1f} %"


def paired_wins(rows, kind: str, key: str, a: str, b: str) -> tuple[int, int, int]:
    """Scenes of ``kind`` where ``a`` scored more / less than ``b`` on ``key``, and the pairs."""
    x = _paired(rows, kind, key, a, b)
    return int(np.sum(x[:, 0] > x[:, 1])), int(np.sum(x[:, 0] < x[:, 1])), len(x)


def observations(rows) -> str:
    """Data-driven notes on why goals were or were not reached (computed from the rows)."""
    out = ["## Observations (computed from the runs)", ""]
    for kind, key, what in (
        ("plant", "coverage_added_1", "plant surface added by the 1st move"),
        ("plant", "target_revealed_1_cm2", "target leaves' area revealed by the 1st move"),
        ("occlusion", "target_revealed_1_cm2", "hidden leaf's area revealed by the 1st move"),
    ):
        for ref in ("random45", "best_of_n"):
            win, lose, n = paired_wins(rows, kind, key, "ours", ref)
            if n:
                out.append(
                    f"- {kind}, {what}: `ours` more than `{ref}` in {win} of {n} scenes, less in "
                    f"{lose} (same start view and noise, paired by seed)."
                )
    for s in ("paper45", "ours"):
        amb = [r for r in rows if r.get("scene") == "ambiguity" and r.get("strategy") == s]
        amb = [r for r in amb if "error" not in r]
        if amb:
            unres = [r for r in amb if not r.get("resolved_3")]
            no_region = [r for r in unres if r.get("moves", 0) == 0]
            moved = [r for r in unres if r.get("moves", 0) > 0]
            res0 = [r for r in amb if r.get("resolved_0")]
            why = collections.Counter(str(r.get("stop_reason", ""))[:60] for r in no_region)
            why_s = "; ".join(f"{k!r} ×{v}" for k, v in why.most_common(4))
            out.append(
                f"- ambiguity, `{s}`: {len(unres)} of {len(amb)} scenes not resolved within 3 moves; "
                f"of these, {len(no_region)} never moved (stop reasons: {why_s}) and {len(moved)} "
                "moved but the segmentation still gave both leaves one label in every view. "
                f"{len(res0)} scenes were already split at the start view (the plane fit did not "
                "merge them: the scene's premise did not hold there)."
            )
        occ = [r for r in rows if r.get("scene") == "occlusion" and r.get("strategy") == s]
        occ = [r for r in occ if "error" not in r]
        if occ:
            still = [r for r in occ if r.get("moves", 0) == 0]
            refused = sum(int(r.get("refused_moves", 0) or 0) for r in occ)
            out.append(
                f"- occlusion, `{s}`: the planner found no occlusion region at the start view in "
                f"{len(still)} of {len(occ)} scenes (no move, no gain); the arm refused {refused} "
                "moves (unreachable or too close to the plant)."
            )
    travel = [
        (r["joint_travel_rad"], r["moves"])
        for r in rows
        if r.get("strategy") == "paper45" and r.get("moves", 0) > 0 and "joint_travel_rad" in r
    ]
    if travel:
        per_move = [t / m for t, m in travel]
        out.append(
            f"- joint travel per 45° move (`paper45`): median {np.median(per_move):.2f} rad "
            f"(Σ_j |Δq_j| along the executed trajectory, retreat paths included)."
        )
    return "\n".join(out)


def stop_reasons(rows, kind, strategy) -> str:
    """Why the runs of ``strategy`` on ``kind`` stopped, counted by typed cause.

    Rows written before the typed cause (``stop_cause``) count by their whole ``stop_reason``.
    """
    counts: dict[str, int] = {}
    for r in rows:
        if r.get("scene") == kind and r.get("strategy") == strategy:
            cause = str(r.get("stop_cause") or r.get("stop_reason") or r.get("error", ""))
            counts[cause] = counts.get(cause, 0) + 1
    return ", ".join(f"{k} ({v})" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))


def _save(fig, path: Path, caption: str) -> tuple[str, str]:
    """Lay out, write and close a figure; returns (file name, caption)."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path.name, caption


def _subplots(nrows: int = 1, ncols: int = 1, figsize=(6.5, 4), **kw):
    """A figure that needs no pyplot state or display backend (it renders with Agg)."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kw)


def make_plots(summ, rows, img_dir: Path, stem: str) -> list[tuple[str, str]]:
    """Write the plots; returns (file name, caption) pairs."""
    img_dir.mkdir(parents=True, exist_ok=True)
    out = []
    # 1. resolved within k
    strategies = _strategies(summ, "ambiguity")
    if strategies:
        fig, ax = _subplots(figsize=(6.5, 4))
        for s in strategies:
            ys = [summ[("ambiguity", s)].values.get(f"resolved_{k}", math.nan) for k in range(4)]
            ax.plot(range(4), [100 * y for y in ys], marker="o", label=s)
        ax.set_xticks(range(4))
        ax.set_xlabel("moves after the start view")
        ax.set_ylabel("ambiguity scenes resolved [%]")
        ax.set_ylim(-3, 103)
        ax.axhline(95, color="grey", lw=0.8, ls="--")
        ax.legend(fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
        out.append(
            _save(
                fig,
                img_dir / f"{stem}_resolved.png",
                "Share of ambiguity scenes whose merged pair is split within k moves.",
            )
        )
    # 2. target area gain distribution (occlusion)
    strategies = _strategies(summ, "occlusion")
    if strategies:
        fig, axes = _subplots(1, 2, figsize=(10, 4), sharey=True)
        for ax, key, title in (
            (axes[0], "target_gain_abs_1_cm2", "after 1 move"),
            (axes[1], "target_gain_abs_cm2", "after the loop"),
        ):
            data = [
                [
                    r[key]
                    for r in rows
                    if r.get("scene") == "occlusion" and r.get("strategy") == s and key in r
                ]
                for s in strategies
            ]
            ax.boxplot(data, showmeans=True)
            ax.set_xticks(range(1, len(strategies) + 1), strategies, rotation=35, fontsize=8)
            ax.set_title(f"occlusion: hidden leaf's new observed area, {title}", fontsize=9)
            ax.grid(alpha=0.3, axis="y")
        axes[0].set_ylabel("observed area gain [cm²] (ground truth)")
        out.append(
            _save(
                fig,
                img_dir / f"{stem}_area_gain.png",
                "Occlusion scenes: gain of the hidden leaf's observed area (box: quartiles, triangle: mean).",
            )
        )
    # 2b. coverage on realistic plants
    strategies = _strategies(summ, "plant")
    if strategies:
        fig, axes = _subplots(1, 2, figsize=(10, 4))
        data = [
            [100 * r["coverage_added_1"] for r in rows
             if r.get("scene") == "plant" and r.get("strategy") == s and "coverage_added_1" in r]
            for s in strategies
        ]  # fmt: skip
        axes[0].boxplot(data, showmeans=True)
        axes[0].set_xticks(range(1, len(strategies) + 1), strategies, rotation=35, fontsize=8)
        axes[0].set_ylabel("plant surface added by the 1st move [%]")
        axes[0].grid(alpha=0.3, axis="y")
        for s in strategies:
            ys = [summ[("plant", s)].values.get("coverage_0_median", math.nan)]
            for k in range(1, 4):
                rs = [r for r in rows if r.get("scene") == "plant" and r.get("strategy") == s]
                v = [r[f"coverage_{k}"] for r in rs if _finite(r.get(f"coverage_{k}"))]
                ys.append(float(np.median(v)) if v else math.nan)
            axes[1].plot(range(4), [100 * y for y in ys], marker="o", label=s)
        axes[1].set_xticks(range(4))
        axes[1].set_xlabel("moves after the start view")
        axes[1].set_ylabel("plant surface seen (median) [%]")
        axes[1].legend(fontsize=7, ncol=2)
        axes[1].grid(alpha=0.3)
        out.append(
            _save(
                fig,
                img_dir / f"{stem}_coverage.png",
                "Plant scenes: surface added by the first move, and coverage after k moves.",
            )
        )
    # 3. SBD and count error per kind
    kinds = [k for k in COLUMNS if any(kk == k for kk, _ in summ)]
    if kinds:
        fig, axes = _subplots(1, 2, figsize=(10, 4))
        strategies = [s for s in ORDER if any((k, s) in summ for k in kinds)]
        w = 0.8 / max(len(kinds), 1)
        for i, k in enumerate(kinds):
            x = np.arange(len(strategies)) + (i - (len(kinds) - 1) / 2) * w
            for ax, key in ((axes[0], "sbd"), (axes[1], "count_error")):
                ys = [
                    summ[(k, s)].values.get(key, math.nan) if (k, s) in summ else math.nan
                    for s in strategies
                ]
                ax.bar(x, ys, w, label=k)
        for ax, title in (
            (axes[0], "SBD of the last view (higher is better)"),
            (axes[1], "fused leaf count error (lower is better)"),
        ):
            ax.set_xticks(range(len(strategies)), strategies, rotation=35, fontsize=8)
            ax.set_title(title, fontsize=9)
            ax.grid(alpha=0.3, axis="y")
            ax.legend(fontsize=7)
        out.append(
            _save(
                fig,
                img_dir / f"{stem}_segmentation.png",
                "Segmentation after the loop: CVPPP SBD and leaf count error, per scene kind.",
            )
        )
    # 4. per-view times
    times = [
        (r["filter_ms"], r["plan_ms"], r.get("arm_plan_ms"))
        for r in rows
        if r.get("strategy") == "ours" and "plan_ms" in r
    ]
    if times:
        t = np.asarray(
            [[a, b, c if c is not None and math.isfinite(c) else np.nan] for a, b, c in times]
        )
        fig, ax = _subplots(figsize=(6.5, 3.5))
        bins = np.linspace(0, max(60.0, float(np.nanmax(t)) * 1.05), 40)
        for j, lab in enumerate(
            (
                "edge flags",
                "planner (seg + regions + NBV + fusion)",
                "arm (IK + trajectory + checks)",
            )
        ):
            col = t[:, j]
            ax.hist(col[np.isfinite(col)], bins=bins, alpha=0.6, label=lab)
        ax.axvline(50, color="grey", ls="--", lw=0.8)
        ax.set_xlabel("time per view [ms] (mean per run, strategy `ours`)")
        ax.set_ylabel("runs")
        ax.legend(fontsize=7)
        out.append(
            _save(
                fig,
                img_dir / f"{stem}_timing.png",
                "Stage times per view inside the evaluation runs.",
            )
        )
    return out


#: Plant sizes of the count table by size: (label, observable leaves from, up to excluded).
COUNT_SIZE_BINS = (("< 20", 0, 20), ("20–34", 20, 35), ("35–49", 35, 50), ("≥ 50", 50, 10**9))


def _count_pairs(rows, strategy: str) -> list[tuple[dict, float, float]]:
    """(row, observable, fused) of the ``plant`` runs of ``strategy`` with a leaf count."""
    out = []
    for r in rows:
        if r.get("scene") != "plant" or r.get("strategy") != strategy or "error" in r:
            continue
        t, m = r.get("leaves_true"), r.get("leaves_model")
        if _finite(t) and _finite(m) and t > 0:
            out.append((r, float(t), float(m)))
    return out


def _count_table(groups: list[tuple[str, list[tuple[float, float]]]], first: str) -> str:
    out = []
    for label, pairs in groups:
        if not pairs:
            continue
        x = np.array(pairs)
        e = (x[:, 1] - x[:, 0]) / x[:, 0]
        out.append(
            [
                label,
                str(len(x)),
                f"{x[:, 0].mean():.1f}",
                f"{x[:, 1].mean():.1f}",
                f"{100 * np.median(e):+.0f} %",
                f"{100 * np.median(np.abs(e)):.0f} %",
                f"{int(np.sum(np.abs(e) <= COUNT_REL_ERROR))} of {len(x)}",
            ]
        )
    return _table(
        [
            first,
            "plants",
            "observable leaves",
            "fused leaves",
            "signed error (median)",
            "error (median)",
            f"within {COUNT_REL_ERROR:.0%}",
        ],
        out,
    )


def count_by_leaf_type(rows, strategy: str = "ours") -> str:
    """The fused leaf count on ``plant`` scenes of ``strategy``, per leaf type (the run's
    ``family``: the plant's one leaf shape or ``mixed``).

    Per type: plants, observable and fused leaves (means), the signed relative error
    ``(fused − observable) / observable`` and its absolute value (medians), and the plants
    within :data:`COUNT_REL_ERROR`. Rows written before the leaf type was recorded have an
    empty ``family``; they are one row, "not recorded".
    """
    pairs = _count_pairs(rows, strategy)
    if not pairs:
        return f"No `plant` runs of `{strategy}` with a leaf count."
    by: dict[str, list[tuple[float, float]]] = {}
    for r, t, m in pairs:
        by.setdefault(str(r.get("family") or ""), []).append((t, m))
    order = sorted(by, key=lambda f: (f == "", f))
    return _count_table([(f"`{f}`" if f else "not recorded", by[f]) for f in order], "leaf type")


def count_by_size(rows, strategy: str = "ours") -> str:
    """:func:`count_by_leaf_type` per plant size instead: the observable leaves, in
    :data:`COUNT_SIZE_BINS`."""
    pairs = _count_pairs(rows, strategy)
    if not pairs:
        return f"No `plant` runs of `{strategy}` with a leaf count."
    groups = [
        (label, [(t, m) for _r, t, m in pairs if lo <= t < hi]) for label, lo, hi in COUNT_SIZE_BINS
    ]
    return _count_table(groups, "observable leaves")


def write_report(summ, rows, meta: dict, out: Path) -> None:
    """Write the markdown report ``out`` and its plots under ``out.parent / 'img'``."""
    out = Path(out)
    img_dir = out.parent / "img"
    stem = out.stem
    plots = make_plots(summ, rows, img_dir, stem)
    cfg = meta.get("config", {})
    L = [
        "# Evaluation of the closed NBV loop",
        "",
        "Generated by `plantnbv eval` (`src/plantnbv/system/evaluate.py`); do not edit by hand — "
        "rerun the command. Every number below is computed from the runs of this execution "
        f"(per-run rows: `{meta.get('csv', '')}`).",
        "",
        f"- command: `{meta.get('command', '')}`",
        f"- scenes per kind: {cfg.get('n_scenes')} (seeds {cfg.get('seed')}…"
        f"{(cfg.get('seed') or 0) + (cfg.get('n_scenes') or 0) - 1}), kinds: {', '.join(cfg.get('kinds', ()))}",
        f"- view budget: {cfg.get('max_views')} views per plant (start view + "
        f"{(cfg.get('max_views') or 1) - 1} moves); noise: {cfg.get('noise')}; upper bound "
        f"samples: {cfg.get('best_of_n')}; random plants: {cfg.get('random_leaves')} leaves",
        f"- machine: {meta.get('machine', '')}; wall time: {_f(meta.get('wall_s'), '{:.0f}')} s "
        + (
            "(the runs' wall times / workers: rebuilt from the runs CSV) "
            if meta.get("wall_from_csv")
            else ""
        )
        + f"(CPU time of the runs: {_f(meta.get('cpu_s'), '{:.0f}')} s); "
        f"runs: {meta.get('runs')}, failed: {meta.get('errors')}",
        "",
        "## Strategies",
        "",
        "All strategies perceive with the same planner (segmentation, regions, fused model) and "
        "stop by the same rule (the planner's); they differ only in where the camera goes when "
        "the planner asks for another view. Moves are executed by the arm bridge's planning core "
        "(IK, joint trajectory, safety checks) on the simulated WAM; the next view is rendered "
        "from the forward kinematics of the reached configuration.",
        "",
        _table(["strategy", "what"], [[f"`{s}`", TITLES.get(s, s)] for s in ORDER]),
        "",
        goals_section(summ, rows),
        "",
    ]
    for kind, title in (
        ("plant", "Realistic plants: curved, cupped leaves on petioles, stems, pot and table"),
        ("occlusion", "Occlusion scenes (paper Fig. 6): a leaf half hidden behind another"),
        (
            "ambiguity",
            "Ambiguity scenes (paper Fig. 7): two overlapping leaves merged by one plane fit",
        ),
        ("random", "Mixed random plants"),
    ):
        if not any(k == kind for k, _ in summ):
            continue
        L += [f"## {title}", "", kind_table(summ, kind), ""]
        L.append(
            "Why runs stopped: "
            + "; ".join(
                f"`{s}`: {stop_reasons(rows, kind, s)}"
                for s in _strategies(summ, kind)
                if s in ("paper45", "ours")
            )
        )
        L.append("")
    if any(k == "plant" for k, _ in summ):
        L += [
            "## The fused leaf count by leaf type (`plant`, `ours`)",
            "",
            "The count's error per leaf type of the plant (`family` in the runs CSV): a signed "
            "error above 0 counts more leaves than are observable. Leaflets of compound leaves "
            "that no segment or track joins count as leaves; leaves the segmentation never "
            "keeps (slivers, small half-hidden leaves) are missing.",
            "",
            count_by_leaf_type(rows, "ours"),
            "",
            "The same per plant size (observable leaves): small plants show each leaf large, "
            "and its pieces count; dense ones hide leaves behind leaves as slivers.",
            "",
            count_by_size(rows, "ours"),
            "",
        ]
    L += [
        "## Goal clearance and feasibility",
        "",
        "Per scene kind and strategy: the poses asked for, those the arm bridge's check called "
        "reachable, refused and executed; then the smallest clearance over all executed goals "
        "(and along their paths) to the surface observed before the move and to the true "
        "foliage, with the number of goals (paths) under 5 cm in brackets.",
        "",
        safety_table(summ),
        "",
        "## Time per run",
        "",
        "Mean wall time and CPU time (all threads of the worker) of one run — loop and scores; "
        "the scene is built once per seed — for budgeting a full evaluation. On a busy machine "
        "the wall time grows and the CPU time does not; a full run takes about "
        "Σ CPU / workers when the cores are free.",
        "",
        timing_table(summ),
        "",
        observations(rows),
        "",
    ]
    if plots:
        L += ["## Plots", ""]
        for name, caption in plots:
            L += [f"![{caption}](img/{name})", "", f"*{caption}*", ""]
    L += ["## Definitions", "", (scoring.__doc__ or "").strip().split("\n\n", 1)[1], ""]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(L) + "\n")
