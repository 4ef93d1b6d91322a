"""Recording a drive: every message the bus publishes or receives, into one bag."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from hev_ems.bag.writer import BagWriter
from hev_ems.messages import bag_topic

METADATA_NAME = 'hev_ems'
"""Name of the MCAP metadata record with what produced the bag."""


class Recorder:
    """Writes (topic, plain message, log time) taps into a bag; thread-safe.

    Args:
        path: the .mcap file to write.
        metadata: what produced the bag (see
        :meth:`hev_ems.online.closed_loop.DriveSetup.metadata`).
    """

    def __init__(self, path: str | Path, metadata: dict[str, str]) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._writer = BagWriter(path, metadata={METADATA_NAME: metadata})
        self._lock = threading.Lock()
        self.count = 0

    def tap(self, topic: str, message: dict[str, Any], log_time_ns: int) -> None:
        """Record one message under its absolute topic name."""
        with self._lock:
            self._writer.write(bag_topic(topic), log_time_ns, message)
            self.count += 1

    def close(self) -> None:
        """Write the summary and the rosbag2 record."""
        with self._lock:
            self._writer.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
