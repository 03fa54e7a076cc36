"""The offline CLI: ``fk`` and ``ik`` JSON contracts."""

from __future__ import annotations

import json

import numpy as np

from plantnbv.arm_bridge.cli import main
from plantnbv.arm_bridge.kinematics import fk
from plantnbv.arm_bridge.model import WamModel


def test_fk_json(capsys):
    q = [0.1, 0.5, -0.2, 1.5, 0.3, -0.4, 0.2]
    assert main(["fk", *map(str, q), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"T_base_flange", "T_base_camera"}
    T_f, T_c = fk(WamModel(), np.array(q))
    np.testing.assert_allclose(out["T_base_flange"], T_f, atol=1e-12)
    np.testing.assert_allclose(out["T_base_camera"], T_c, atol=1e-12)


def test_ik_json_flange_and_camera(tmp_path, capsys):
    wam = WamModel()
    rng = np.random.default_rng(0)
    qs = [wam.random_q(rng, 0.1) for _ in range(3)]
    far = np.eye(4)
    far[0, 3] = 3.0  # unreachable
    for frame in ("flange", "camera"):
        targets = [fk(wam, q)[0 if frame == "flange" else 1].tolist() for q in qs] + [far.tolist()]
        path = tmp_path / f"t_{frame}.json"
        path.write_text(json.dumps(targets))
        rc = main(["ik", "--targets", str(path), "--json", "--frame", frame])
        res = json.loads(capsys.readouterr().out)
        assert rc == 1  # one target failed
        assert [r["ok"] for r in res] == [True, True, True, False]
        for r, T in zip(res[:3], targets[:3], strict=True):
            assert set(r) >= {"ok", "q", "position_error_m", "rotation_error_rad", "time_ms"}
            T_got = fk(wam, np.array(r["q"]))[0 if frame == "flange" else 1]
            np.testing.assert_allclose(T_got, T, atol=1e-4)
            assert r["position_error_m"] < 1e-5 and r["time_ms"] >= 0
        assert res[3]["q"] is None and res[3]["position_error_m"] > 1.0


def test_bad_targets_file_is_a_clear_error(tmp_path, capsys):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    assert main(["ik", "--targets", str(p), "--json"]) == 2
    assert "cannot read a JSON list" in capsys.readouterr().err


def test_fk_with_too_few_values_says_it_needs_seven(capsys):
    assert main(["fk", "0", "0", "0"]) == 2
    assert "fk needs 7 joint values" in capsys.readouterr().err


def test_the_shipped_example_targets_solve(capsys):
    from pathlib import Path

    example = Path(__file__).resolve().parents[2] / "arm_bridge" / "examples" / "targets.json"
    assert main(["ik", "--targets", str(example), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert len(res) == 3 and all(r["ok"] and r["position_error_m"] < 1e-5 for r in res)
