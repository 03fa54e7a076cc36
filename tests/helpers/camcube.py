"""The CamCube 3.0 intrinsics the tests use (the values of edge/data/camcube3.toml)."""

from __future__ import annotations

import numpy as np

CAMCUBE_K = np.array([[273.14, 0.0, 107.87], [0.0, 273.49, 98.38], [0.0, 0.0, 1.0]])
CAMCUBE_D = np.array([-0.4867, 0.5539, 0.00222, -0.00301, 0.0])
