"""Errors of the record/replay package (all derive from :class:`PlantNBVError`)."""

from __future__ import annotations

from plantnbv.common.errors import PlantNBVError


class RecordError(PlantNBVError):
    """Base of every record/replay error."""


class McapFormatError(RecordError):
    """A file is not an MCAP file, or is damaged beyond what the tolerant reader can skip."""
