"""Public IMU data sets with orientation truth: RepoIMU CSV and BROAD ``.mat``.

Read with :mod:`ebike_viz.datasets` (axes, units and the reference's alignment are
described there).  The sensor is the body whose attitude the reference gives, so no
rotation is searched (the identity), and it does not travel: speed 0, not stale.  The
reference roll and pitch become a truth file beside the recording
(``RIDE.truth.csv``) that ``ebike-viz evaluate RIDE.mcap --truth RIDE.truth.csv``
scores.
"""

from __future__ import annotations

import numpy as np

from ebike_viz.datasets import DatasetError, ImuRecording, load_broad, load_repoimu
from ebike_viz.importers.core import ImportFileError, SourceLog, Stream
from ebike_viz.importers.tables import InputFile

REPOIMU = "repoimu"
BROAD = "broad"


def claims_repoimu(f: InputFile, header: str) -> bool:
    return header.startswith("Time (s);Vicon Orientation")


def claims_broad(f: InputFile, header: str) -> bool:
    if f.member is not None:
        return False
    head = f.read_bytes(128)
    return head.startswith(b"MATLAB 5.0 MAT-file")


def _log(name: str, f: InputFile, rec: ImuRecording) -> SourceLog:
    return SourceLog(
        name, [f.label], Stream(rec.time_ns, rec.accel_mps2), Stream(rec.time_ns, rec.gyro_radps),
        None, truth=(rec.time_ns, rec.roll_rad, rec.pitch_rad), stationary=True,
        body_axes=True, settings={"dataset": rec.name})


def load_repoimu_files(files: list[tuple[InputFile, str]], options: dict[str, str]) -> SourceLog:
    if len(files) != 1:
        raise ImportFileError("RepoIMU: import one CSV at a time")
    f = files[0][0]
    if f.member is not None:
        raise ImportFileError("RepoIMU: unzip the CSV first")
    try:
        return _log(REPOIMU, f, load_repoimu(f.path))
    except DatasetError as exc:
        raise ImportFileError(str(exc)) from None


def load_broad_files(files: list[tuple[InputFile, str]], options: dict[str, str]) -> SourceLog:
    if len(files) != 1:
        raise ImportFileError("BROAD: import one trial's .mat file at a time")
    f = files[0][0]
    try:
        rec = load_broad(f.path)
    except DatasetError as exc:
        raise ImportFileError(str(exc)) from None
    if not np.all(np.isfinite(rec.accel_mps2)):
        raise ImportFileError(f"{f.label}: the IMU data hold non-numbers")
    return _log(BROAD, f, rec)
