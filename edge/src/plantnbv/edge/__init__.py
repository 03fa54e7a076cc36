"""plantnbv's camera-side process: ToF camera sources, per-pixel flags, frames over Zenoh.

The core (everything but :mod:`plantnbv.edge.sim`) imports without open3d; the simulator is the
``plantnbv-edge[sim]`` extra and is imported only when ``--camera sim`` or ``snapshot`` is used.
See ``docs/edge.md``.
"""
