"""CSV export, one row per SENSOR sample, written incrementally with pyarrow (C speed).

Columns are those of :func:`ebike_viz.ride.sample_columns`: ``t_s`` (firmware
time since the first SENSOR sample, unwrapped), ``roll_deg``, ``pitch_deg``,
``yaw_rate_dps``, ``accel_mps2``, ``speed_mps``, ``motor_force_N`` (shadow
command), ``fw_motor_force_N``, then the components and the raw signals.
Each block is flushed when written, so an interrupted export keeps every
row written so far.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from ebike_viz.ride import RideBlock, sample_columns


class CsvSink:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = self.path.open("wb")
        self._writer: pacsv.CSVWriter | None = None
        self.rows = 0

    def write(self, block: RideBlock) -> None:
        if not len(block):
            return
        cols = sample_columns(block)
        table = pa.table({k: pa.array(np.ascontiguousarray(v)) for k, v in cols.items()})
        if self._writer is None:
            self._writer = pacsv.CSVWriter(
                self._file, table.schema, write_options=pacsv.WriteOptions(quoting_header="none")
            )
        self._writer.write_table(table)
        self._file.flush()
        self.rows += table.num_rows

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._file.close()
