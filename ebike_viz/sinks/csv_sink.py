"""Output ``csv``: one row per sample, written incrementally with pyarrow (C speed).

Columns are those of :func:`ebike_viz.ride.table.sample_columns`: ``t_s``
(firmware time since the first sample, unwrapped), the paper shadow's
``roll_deg``, ``pitch_deg``, ``yaw_rate_dps``, ``accel_mps2``, ``speed_mps``,
``motor_force_N`` (shadow command), ``fw_motor_force_N``, then the components,
the raw signals, and one prefixed group per further estimator.  Values are
rounded to 6 decimals (µs, µdeg, µN: far below any sensor's resolution), which
halves the file and the time to write it.  A writer thread formats the blocks
while the pipeline decodes the next one.  The table is written to a temporary
file beside the target and renamed into place when complete.
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path
from typing import Self

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from ebike_viz.errors import OutputError
from ebike_viz.ride import RideBlock
from ebike_viz.ride.table import sample_columns
from ebike_viz.sinks import register_sink
from ebike_viz.sinks.base import PendingFile, Sink, SinkOptions

DECIMALS = 6
QUEUE_BLOCKS = 3


@register_sink
class CsvSink(Sink):
    name = "csv"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.label = f"CSV export {self.path}"
        self._pending = PendingFile(self.path)
        try:
            self._file = self._pending.temp.open("wb")
        except OSError as exc:
            self._pending.discard()
            raise OutputError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self._writer: pacsv.CSVWriter | None = None
        self.rows = 0
        self._error: BaseException | None = None
        self._queue: queue.Queue[pa.Table | None] = queue.Queue(QUEUE_BLOCKS)
        self._thread = threading.Thread(target=self._run, name="csv-writer", daemon=True)
        self._thread.start()

    @classmethod
    def open(cls, target: str, options: SinkOptions) -> Self:
        return cls(target)

    @property
    def outputs(self) -> list[Path]:
        return [self.path] if self._pending.done and self._error is None else []

    def write(self, block: RideBlock) -> None:
        if self._error is not None:
            raise self._failure()
        if not len(block):
            return
        table = pa.table({
            name: pa.array(np.round(values, DECIMALS) if values.dtype.kind == "f" else values)
            for name, values in sample_columns(block).items()
        })
        self._queue.put(table)

    def close(self) -> None:
        if self._pending.done:
            return
        self._queue.put(None)
        self._thread.join()
        try:
            if self._writer is not None:
                self._writer.close()
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:
            self._error = self._error or exc
        finally:
            self._file.close()
        if self._error is not None:
            self._pending.discard()
            raise self._failure()
        self._pending.commit()

    def abort(self) -> None:
        if self._pending.done:
            return
        self._error = self._error or OutputError("aborted")
        self._queue.put(None)
        self._thread.join()
        self._file.close()
        self._pending.discard()

    def _failure(self) -> OutputError:
        exc = self._error
        why = getattr(exc, "strerror", None) or str(exc)
        return OutputError(f"cannot write {self.path}: {why}; no CSV was written")

    def _run(self) -> None:
        while (table := self._queue.get()) is not None:
            if self._error is not None:
                continue
            try:
                if self._writer is None:
                    self._writer = pacsv.CSVWriter(self._file, table.schema,
                                                   write_options=pacsv.WriteOptions(
                                                       quoting_header="none"))
                self._writer.write_table(table)
                self.rows += table.num_rows
            except (OSError, pa.ArrowException) as exc:  # disk full: report, keep draining
                self._error = exc
