"""Record the simulated calibration session recordings/calibration.mcap (see recordings/README.md).

The WAM (IK with the simulator's true camera mount) shows the camera the ``board`` scene's
ChArUco board from N random views at 0.22–0.38 m; each view gives one ArmState and one settled
Frame, written with the recorder's MCAP writer and raw channels (plantnbv.system.calib_session).

Usage: ``python recordings/make_calibration.py OUT.mcap [--views N] [--seed S] [--no-noise]``
"""

from __future__ import annotations

import argparse
import json
import sys


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("--views", type=int, default=16, help="arm poses (16)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-noise", action="store_true", help="noise-free images and joints")
    a = ap.parse_args()

    from plantnbv.system.calib_session import SessionSpec, record_session

    spec = SessionSpec(
        n_views=a.views,
        seed=a.seed,
        noise=not a.no_noise,
        joint_noise_rad=0.0 if a.no_noise else SessionSpec.joint_noise_rad,
    )
    summary = record_session(a.out, spec)
    print(json.dumps({k: v for k, v in summary.items() if k != "truth"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
