"""Record plantnbv sessions to MCAP and replay them (docs/recording.md).

* :mod:`.recorder` — ``plantnbv-record``: every sample under ``plantnbv/**`` to an MCAP channel
  named by its key, msgpack bytes unchanged, plus viewing channels in Foxglove's well-known
  protobuf schemas (:mod:`.viewing`), crash-safe (small chunks, periodic flush).
* :mod:`.player` — ``plantnbv-replay``: the raw channels back onto Zenoh with the original timing.
* :mod:`.reader` — a reading API tolerant of truncated files (:func:`.reader.iter_messages`).
* :mod:`.recover`, :mod:`.info` — repair a file cut short; summarise a file.
"""

from plantnbv.common.record.errors import McapFormatError, RecordError
from plantnbv.common.record.reader import iter_messages

__all__ = ["McapFormatError", "RecordError", "iter_messages"]
