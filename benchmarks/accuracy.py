"""Accuracy of the estimators against truth: simulated rides and real IMU data.

    .venv/bin/python benchmarks/accuracy.py [--markdown]

Estimators: the paper's observer (``PaperObserver``), ``improved``, and, when
the ``eval`` extra is installed (``pip install -e '.[eval]'``), Madgwick and
Mahony from ``ahrs`` and Fusion from ``imufusion``, each with its default
gains, all on the same samples (bike frame FLU).  Data sets:

* ``paper ride``: ``ebike_viz.sim`` scenario ``paper``, 200 Hz, seed 1 (tuning);
* ``commute, faults``: ``recordings/commute-faults.bin`` (dropped frames, bit
  flips, garbage, a reboot, a disconnect), decoded by the bridge (tuning: it
  showed the start-up averaging and the in-motion bias were needed);
* ``paper ride, tilted mount``: scenario ``paper``, seed 2, with the IMU turned
  2° in roll and 3° in pitch on the bike (rotated here) (held out);
* ``dublin, faults``: scenario ``dublin`` (a real ride's profile), 200 Hz,
  seed 7, 0.5 % frames dropped, a reboot and a disconnect (held out);
* ``RepoIMU`` (tuning) and ``BROAD trial 10`` (held out): ``recordings/real/``.

RMS and max error of roll, pitch (°), yaw rate (°/s), longitudinal
acceleration (m/s²) and assist force (N, eq. 2 with the limits) where the
truth has them; the first 10 s of a ride and 5 s of real data are skipped.
The real data have no wheel: speed 0, not stale; ``improved`` is given the
identity mount there (the sensor is the body whose attitude is the truth).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ebike_viz.assist import assist_command
from ebike_viz.config import Config
from ebike_viz.datasets import load_broad, load_repoimu, roll_pitch_from_quaternion
from ebike_viz.estimators.improved import ImprovedEstimator
from ebike_viz.estimators.paper import PaperObserver
from ebike_viz.frames import world_from_bike
from ebike_viz.sim import read_truth_csv, simulate
from ebike_viz.sim.truth import truth_columns
from firmware_bridge.decoders.ebike_v1 import EbikeV1Decoder
from firmware_bridge.timebase import WRAP_US

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT / "recordings" / "real"
QUANTITIES = (("roll", "°"), ("pitch", "°"), ("yaw rate", "°/s"), ("accel", "m/s²"),
              ("force", "N"))
TILT_DEG = (2.0, 3.0)  # roll, pitch of the mount on the tilted ride


@dataclass(frozen=True, slots=True)
class Chunk:
    """Samples as every estimator reads them (both names of the wheel speed field)."""

    time_ns: np.ndarray
    segment: np.ndarray
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    wheel_speed_mps: np.ndarray
    status: np.ndarray


@dataclass(frozen=True, slots=True)
class Case:
    name: str
    chunk: Chunk
    truth: dict[str, np.ndarray]  # quantity → values in the table's units (NaN: none)
    skip_s: float
    real: bool  # real data: no wheel, given identity mount for "improved"
    tuned: bool  # used for tuning (else held out)


def _ride_case(name: str, samples, truth: dict[str, np.ndarray], row: np.ndarray, *,
               tuned: bool, tilt_deg: tuple[float, float] | None = None) -> Case:
    acc, gyr = samples.accel_mps2, samples.gyro_radps
    if tilt_deg is not None:
        # the IMU turned by R on the bike measures Rᵀ·(bike-frame vector)
        rot = world_from_bike(np.radians(tilt_deg[0]), np.radians(tilt_deg[1]), 0.0)
        acc, gyr = acc @ rot, gyr @ rot
    chunk = Chunk(samples.time_ns, samples.segment, np.ascontiguousarray(acc),
                  np.ascontiguousarray(gyr), samples.wheel_speed_mps, samples.status)
    pick = {"roll": "roll_deg", "pitch": "pitch_deg", "yaw rate": "yaw_rate_dps",
            "accel": "accel_mps2", "force": "motor_force_N"}
    return Case(name, chunk, {q: np.asarray(truth[c])[row] for q, c in pick.items()}, 10.0,
                False, tuned)


def _align(rec_us: np.ndarray, fw: np.ndarray) -> np.ndarray:
    """Truth row of each decoded sample on the firmware clock (as ``ebike-viz evaluate``)."""
    first = np.flatnonzero((fw - rec_us[0]) % WRAP_US == 0)
    want = rec_us + (fw[first[0]] - rec_us[0])
    pos = np.clip(np.searchsorted(fw, want), 0, fw.size - 1)
    if not np.all(fw[pos] == want):
        raise RuntimeError("decoded samples without a truth row")
    return pos


def simulated_case(name: str, *, seed: int, tuned: bool, tilt: bool = False,
                   scenario: str = "paper", faults: str | None = None) -> Case:
    sim = simulate(scenario, seed=seed, rate_hz=200, faults=faults)
    samples = EbikeV1Decoder(mount=Config().imu_mount).feed(sim.stream.data).samples
    truth = truth_columns(sim.ride)
    row = _align(samples.time_ns // 1000, truth["fw_time_us"].astype(np.int64))
    return _ride_case(name, samples, truth, row, tuned=tuned, tilt_deg=TILT_DEG if tilt else None)


def faults_case(*, tuned: bool) -> Case:
    stream = EbikeV1Decoder(mount=Config().imu_mount)
    samples = stream.feed((ROOT / "recordings" / "commute-faults.bin").read_bytes()).samples
    table = read_truth_csv(ROOT / "recordings" / "commute-faults.truth.csv.gz")
    truth = {c: table[c] for c in table.columns}
    row = _align(samples.time_ns // 1000, truth["fw_time_us"].astype(np.int64))
    return _ride_case("commute, faults", samples, truth, row, tuned=tuned)


def real_case(rec, *, tuned: bool) -> Case:
    chunk = Chunk(rec.time_ns, rec.segment, rec.accel_mps2, rec.gyro_radps, rec.wheel_speed_mps,
                  rec.status)
    nan = np.full(len(rec), np.nan)
    truth = {"roll": np.degrees(rec.roll_rad), "pitch": np.degrees(rec.pitch_rad),
             "yaw rate": nan, "accel": nan, "force": nan}
    return Case(rec.name, chunk, truth, 5.0, True, tuned)


# -- estimators: chunk → quantity → values in the table's units ---------------------------------

Run = Callable[[Case], dict[str, np.ndarray]]


def _force(config: Config, accel: np.ndarray, g3: np.ndarray, wheel: np.ndarray) -> np.ndarray:
    return assist_command(accel, g3, wheel, assist=config.assist, bike=config.bike).motor_force_N


def run_paper(case: Case) -> dict[str, np.ndarray]:
    config = Config()
    e = PaperObserver(config).process(case.chunk)
    return {"roll": np.degrees(e.roll_rad), "pitch": np.degrees(e.pitch_rad),
            "yaw rate": np.degrees(e.yaw_rate_radps), "accel": e.accel_mps2,
            "force": _force(config, e.accel_mps2, e.gravity_mps2[:, 2],
                            case.chunk.wheel_speed_mps)}


def run_improved(case: Case) -> dict[str, np.ndarray]:
    config = Config()
    if case.real:
        config = dataclasses.replace(config, improved=dataclasses.replace(
            config.improved, mount_calibration="given"))
    e = ImprovedEstimator(config).process(case.chunk)
    return {"roll": np.degrees(e.roll_rad), "pitch": np.degrees(e.pitch_rad),
            "yaw rate": np.degrees(e.yaw_rate_radps), "accel": e.accel_mps2,
            "force": _force(config, e.accel_mps2, e.gravity_mps2[:, 2], case.chunk.wheel_speed_mps)}


def _from_quaternions(q: np.ndarray) -> dict[str, np.ndarray]:
    roll, pitch = roll_pitch_from_quaternion(q)
    return {"roll": np.degrees(roll), "pitch": np.degrees(pitch)}


def _rate_hz(case: Case) -> float:
    return 1e9 / float(np.median(np.diff(case.chunk.time_ns)))


def run_ahrs(filter_name: str) -> Run:
    def run(case: Case) -> dict[str, np.ndarray]:
        import ahrs

        cls = getattr(ahrs.filters, filter_name)
        f = cls(gyr=case.chunk.gyro_radps, acc=case.chunk.accel_mps2, frequency=_rate_hz(case))
        return _from_quaternions(f.Q)

    return run


def run_fusion(case: Case) -> dict[str, np.ndarray]:
    import imufusion

    ahrs = imufusion.Ahrs()
    ahrs.set_sample_period(1.0 / _rate_hz(case))
    gyro_dps = np.degrees(case.chunk.gyro_radps)
    accel_g = case.chunk.accel_mps2 / 9.80665
    q = np.empty((len(gyro_dps), 4))
    for i in range(len(gyro_dps)):
        ahrs.update_no_magnetometer(gyro_dps[i], accel_g[i])
        q[i] = ahrs.get_quaternion()
    return _from_quaternions(q)


def estimators() -> dict[str, Run]:
    out: dict[str, Run] = {"paper": run_paper, "improved": run_improved}
    try:
        import ahrs  # noqa: F401

        out["Madgwick (ahrs)"] = run_ahrs("Madgwick")
        out["Mahony (ahrs)"] = run_ahrs("Mahony")
    except ImportError:
        logging.warning("ahrs is not installed: no Madgwick/Mahony rows (pip install -e '.[eval]')")
    try:
        import imufusion  # noqa: F401

        out["Fusion (imufusion)"] = run_fusion
    except ImportError:
        logging.warning("imufusion is not installed: no Fusion rows")
    return out


def score(case: Case, values: dict[str, np.ndarray]) -> dict[str, tuple[float, float]]:
    t = (case.chunk.time_ns - case.chunk.time_ns[0]) * 1e-9
    use = t >= case.skip_s
    out = {}
    for q, _ in QUANTITIES:
        if q not in values:
            continue
        err = values[q] - case.truth[q]
        if q == "roll":
            err = (err + 180.0) % 360.0 - 180.0  # RepoIMU rolls past ±180°
        err = err[use & np.isfinite(err)]
        if err.size:
            out[q] = (float(np.sqrt(np.mean(err * err))), float(np.max(np.abs(err))))
    return out


def cases() -> list[Case]:
    return [
        simulated_case("paper ride", seed=1, tuned=True),
        faults_case(tuned=True),
        simulated_case("paper ride, tilted mount", seed=2, tuned=False, tilt=True),
        simulated_case("dublin, faults", seed=7, tuned=False, scenario="dublin",
                       faults="drop=0.005,reboot,disconnect"),
        real_case(load_repoimu(REAL / "repoIMU.csv"), tuned=True),
        real_case(load_broad(REAL / "broad_10_undisturbed_slow_translation_A.mat"), tuned=False),
    ]


def table(results: list[tuple[Case, str, dict[str, tuple[float, float]]]]) -> str:
    head = "| data set | estimator | " + " | ".join(f"{q} {u}" for q, u in QUANTITIES) + " |"
    lines = [head, "|" + "---|" * (2 + len(QUANTITIES))]
    for case, name, s in results:
        label = f"{case.name} ({'tuning' if case.tuned else 'held out'})"
        cells = [f"{s[q][0]:.3f} / {s[q][1]:.2f}" if q in s else "" for q, _ in QUANTITIES]
        lines.append(f"| {label} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    runs = estimators()
    results = []
    t0 = time.perf_counter()
    for case in cases():
        for name, run in runs.items():
            results.append((case, name, score(case, run(case))))
    print("RMS / max error; rides skip 10 s, real data 5 s\n")
    print(table(results))
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
