"""Adapters for real ToF cameras, one module per vendor SDK.

Each adapter implements :class:`plantnbv.edge.camera.TofCamera`, imports its SDK only inside the
adapter (so the edge runs without it), raises
:class:`~plantnbv.edge.errors.MissingDependencyError` naming what to install when the SDK is
missing, registers itself with ``@CAMERAS.register("name")`` and is declared by module in
:data:`plantnbv.edge.camera.CAMERAS` (imported only when chosen). The contract
is written out in ``docs/edge.md`` ("Adding a real camera driver").
"""
