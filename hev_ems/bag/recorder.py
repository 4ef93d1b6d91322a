"""Recording a drive: every message the bus publishes or receives, into one bag."""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
from pathlib import Path
from typing import Any

from hev_ems.bag.errors import BagError
from hev_ems.bag.writer import BagWriter
from hev_ems.messages import bag_topic

METADATA_NAME = 'hev_ems'
"""Name of the MCAP metadata record with what produced the bag."""


class Recorder:
    """Writes (topic, plain message, log time) taps into a bag; thread-safe.

    The bag is written under its own name in a hidden temporary folder beside ``path`` and moved
    to ``path`` by :meth:`close`, so an older bag of that name is replaced only by a complete
    one; :meth:`abort` (or leaving the ``with`` block by an exception, KeyboardInterrupt
    included) removes the partial bag and leaves ``path`` as it was.

    Args:
        path: the .mcap file to write.
        metadata: what produced the bag (see
        :meth:`hev_ems.online.closed_loop.DriveSetup.metadata`).

    Raises:
        BagError: the bag cannot be created.
    """

    def __init__(self, path: str | Path, metadata: dict[str, str]) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._folder = Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.', suffix='.partial',
                                                 dir=self.path.parent))
        except OSError as err:
            raise BagError(f'cannot create bag {str(self.path)!r}: {err.strerror or err}') from err
        try:
            # Same file name: the rosbag2 record inside the bag names its own file.
            self._writer = BagWriter(self._folder / self.path.name,
                                     metadata={METADATA_NAME: metadata})
        except BaseException:
            shutil.rmtree(self._folder, ignore_errors=True)
            raise
        self._lock = threading.Lock()
        self._done = False
        self.count = 0

    def tap(self, topic: str, message: dict[str, Any], log_time_ns: int) -> None:
        """Record one message under its absolute topic name."""
        with self._lock:
            self._writer.write(bag_topic(topic), log_time_ns, message)
            self.count += 1

    def close(self) -> None:
        """Write the summary and the rosbag2 record, and move the bag to its path."""
        with self._lock:
            if self._done:
                return
            self._done = True
            try:
                self._writer.close()
                os.replace(self._folder / self.path.name, self.path)
            finally:
                shutil.rmtree(self._folder, ignore_errors=True)

    def abort(self) -> None:
        """Drop the partial bag; an older file at the path stays as it was."""
        with self._lock:
            if self._done:
                return
            self._done = True
            try:
                self._writer.close()
            except (BagError, OSError):
                pass  # the partial file is removed below either way
            finally:
                shutil.rmtree(self._folder, ignore_errors=True)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
