"""CSV export, one row per SENSOR sample, written incrementally with pyarrow (C speed).

Columns are those of :func:`ebike_viz.ride.sample_columns`: ``t_s`` (firmware
time since the first SENSOR sample, unwrapped), ``roll_deg``, ``pitch_deg``,
``yaw_rate_dps``, ``accel_mps2``, ``speed_mps``, ``motor_force_N`` (shadow
command), ``fw_motor_force_N``, then the components and the raw signals.
Values are rounded to 6 decimals (µs, µdeg, µN: far below any sensor's
resolution), which halves the file and the time to write it.  A writer
thread formats the blocks while the pipeline decodes the next one; each
block is flushed when written, so an interrupted export keeps every row
written so far.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from ebike_viz.ride import RideBlock, sample_columns

DECIMALS = 6
QUEUE_BLOCKS = 3


class CsvSink:
    name = "CSV export"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = self.path.open("wb")
        self._writer: pacsv.CSVWriter | None = None
        self.rows = 0
        self._error: BaseException | None = None
        self._queue: queue.Queue[pa.Table | None] = queue.Queue(QUEUE_BLOCKS)
        self._thread = threading.Thread(target=self._run, name="csv-writer", daemon=True)
        self._thread.start()

    def write(self, block: RideBlock) -> None:
        if self._error is not None:
            raise self._error
        if not len(block):
            return
        table = pa.table({
            name: pa.array(np.round(values, DECIMALS) if values.dtype.kind == "f" else values)
            for name, values in sample_columns(block).items()
        })
        self._queue.put(table)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()
        if self._writer is not None:
            self._writer.close()
        self._file.close()
        if self._error is not None:
            raise self._error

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
                self._file.flush()
                self.rows += table.num_rows
            except (OSError, pa.ArrowException) as exc:  # disk full: report, keep draining
                self._error = exc
