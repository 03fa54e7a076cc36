"""plantnbv.common: messages, codec, key expressions, Zenoh sessions, node base, record/replay."""

__version__ = "0.1.0"
