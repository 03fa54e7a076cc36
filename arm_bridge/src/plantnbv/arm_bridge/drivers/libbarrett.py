"""libbarrett adapter (placeholder with the documented contract; needs the WAM PC's SDK)."""

from __future__ import annotations

from plantnbv.arm_bridge.drivers.sdk_adapter import SdkAdapterArm

INSTALL_HINT = (
    "the libbarrett Python bindings are not installed: build libbarrett "
    "(https://git.barrett.com/software/libbarrett) with -DWITH_PYTHON=ON on the WAM PC, or run "
    "the bridge with --arm zenoh against a driver process on the WAM PC"
)


class LibbarrettArm(SdkAdapterArm):
    """Streams setpoints into libbarrett's ``trackReferenceSignal`` (not implemented here)."""

    kind = "libbarrett"
    sdk_module = "barrett"
    install_hint = INSTALL_HINT
