"""Scenario profiles shaped by a real ride: 1 Hz speed, position and altitude → scenario TOML.

For the DualEMobility trips (MIT licence; columns ``timestamp, position_lat,
position_long, altitude, distance, speed`` in km/h) and any CSV with those
columns.  The target speed is the recorded wheel speed (smoothed, a knot
every ``knot_s``); the route is the recorded track: heading from the smoothed
positions along the recorded distance, cut into 20 m pieces, consecutive
turning pieces merged into one bend; grade from the smoothed altitude.
Pure numpy; the output is text, written by the caller.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ebike_viz.errors import ScenarioError

GRID_M = 2.0  # track resampling step
PIECE_M = 20.0  # route segments along straights
TURN_THRESHOLD_DEG = 4.0  # a piece turning less is straight
MAX_GRADE_PCT = 10.0
EARTH_M_PER_DEG = 111_320.0


def read_trip(path: str | Path) -> dict[str, np.ndarray]:
    """The columns a profile needs, as float arrays."""
    need = ("timestamp", "position_lat", "position_long", "altitude", "distance", "speed")
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise ScenarioError(f"cannot read trip {path}: {exc.strerror or exc}") from None
    if not rows or any(c not in rows[0] for c in need):
        raise ScenarioError(f"trip {path} needs the columns {', '.join(need)}")
    return {c: np.array([float(r[c]) for r in rows]) for c in need}


def trip_scenario_toml(
    path: str | Path, *, start_s: float = 0.0, duration_s: float = 300.0, knot_s: float = 2.0,
    name: str = "trip", credit: str = "",
) -> str:
    """A scenario TOML text for ``duration_s`` of the trip from ``start_s``."""
    trip = read_trip(path)
    t = trip["timestamp"] - trip["timestamp"][0]
    keep = (t >= start_s) & (t <= start_s + duration_s)
    if np.count_nonzero(keep) < 10:
        raise ScenarioError(f"trip {path} has fewer than 10 rows between {start_s:g} and "
                            f"{start_s + duration_s:g} s")
    t = t[keep] - start_s
    speed = gaussian_filter1d(trip["speed"][keep], 1.5)
    dist = trip["distance"][keep] - trip["distance"][keep][0]
    lat, lon, alt = trip["position_lat"][keep], trip["position_long"][keep], trip["altitude"][keep]

    knots_t = np.arange(0.0, t[-1] + 1e-9, knot_s)
    knots_v = np.clip(np.interp(knots_t, t, speed), 0.0, 45.0)
    if knots_v[0] > 0:  # the ride starts from standstill
        knots_t = np.concatenate([[0.0], knots_t[1:] + 3.0])
        knots_v = np.concatenate([[0.0], knots_v[1:]])

    # track along the recorded distance
    moving = np.concatenate([[True], np.diff(dist) > 0.05])
    d, la, lo, al = dist[moving], lat[moving], lon[moving], alt[moving]
    grid = np.arange(0.0, d[-1], GRID_M)
    x = np.interp(grid, d, (lo - lo[0]) * EARTH_M_PER_DEG * math.cos(math.radians(la[0])))
    y = np.interp(grid, d, (la - la[0]) * EARTH_M_PER_DEG)
    x, y = gaussian_filter1d(x, 3.0), gaussian_filter1d(y, 3.0)  # σ = 6 m
    heading = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    grade = np.gradient(gaussian_filter1d(np.interp(grid, d, al), 20.0), GRID_M) * 100.0
    grade = np.clip(grade, -MAX_GRADE_PCT, MAX_GRADE_PCT)

    per = int(PIECE_M / GRID_M)
    edges = np.arange(0, grid.size, per)
    turns = np.degrees(np.diff(heading[np.append(edges, grid.size - 1)]))
    segments: list[list[float]] = []  # [length, turn, grade at end]
    for i, turn in enumerate(turns):
        end = min(edges[i] + per, grid.size - 1)
        length = (end - edges[i]) * GRID_M
        if length < 1.0:
            continue
        g_end = float(grade[end])
        bending = abs(turn) >= TURN_THRESHOLD_DEG
        if bending and segments and segments[-1][1] != 0 and np.sign(segments[-1][1]) == np.sign(turn):
            segments[-1][0] += length
            segments[-1][1] += turn
            segments[-1][2] = g_end
        else:
            segments.append([length, float(turn) if bending else 0.0, g_end])
    for seg in segments:  # keep every bend wider than the simulator's 2 m limit
        seg[1] = float(np.clip(seg[1], -0.24 * seg[0] * 180 / math.pi, 0.24 * seg[0] * 180 / math.pi))

    lines = [f"# {line}" if line else "#" for line in credit.splitlines()]
    lines += [
        f'name = "{name}"',
        f'description = "{duration_s:g} s of a real ride ({Path(path).name} from {start_s:g} s): '
        'its speed, track and grade"',
        f"duration_s = {float(knots_t[-1]):g}",
        "repeat = true",
        "",
        "speed_kmh = [",
    ]
    pairs = [f"[{tk:g}, {vk:.1f}]" for tk, vk in zip(knots_t, knots_v, strict=True)]
    lines += ["  " + ", ".join(pairs[i : i + 8]) + "," for i in range(0, len(pairs), 8)]
    lines.append("]")
    for length, turn, g in segments:
        lines += ["", "[[route]]", f"length_m = {length:g}"]
        if turn:
            lines.append(f"turn_deg = {turn:.1f}")
        lines += [f"grade_pct = {g:.2f}", f"ramp_m = {length:g}"]
    return "\n".join(lines) + "\n"


CREDIT = """Shaped by a real ride: {trip}, seconds {start:g} to {end:g}, of the DualEMobility data set
(repository SFIEssential/DualEMobilityData-datasets; an Eleglide T1 e-bike in Dublin).
Regenerate: python -m ebike_viz.sim.trips TRIP_CSV --start {start:g} --duration {duration:g} --name {name}

MIT License

Copyright (c) 2023 Mormorion

Permission is hereby granted, free of charge, to any person obtaining a copy
of this software and associated documentation files (the "Software"), to deal
in the Software without restriction, including without limitation the rights
to use, copy, modify, merge, publish, distribute, sublicense, and/or sell
copies of the Software, and to permit persons to whom the Software is
furnished to do so, subject to the following conditions:

The above copyright notice and this permission notice shall be included in all
copies or substantial portions of the Software.

THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR
IMPLIED, INCLUDING BUT NOT LIMITED TO THE WARRANTIES OF MERCHANTABILITY,
FITNESS FOR A PARTICULAR PURPOSE AND NONINFRINGEMENT. IN NO EVENT SHALL THE
AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES OR OTHER
LIABILITY, WHETHER IN AN ACTION OF CONTRACT, TORT OR OTHERWISE, ARISING FROM,
OUT OF OR IN CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN THE
SOFTWARE."""


def main(argv: list[str] | None = None) -> int:
    """``python -m ebike_viz.sim.trips TRIP.csv [--start S] [--duration S] [--name N]`` → TOML on stdout."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(description="a scenario TOML from a recorded 1 Hz ride")
    parser.add_argument("trip", type=Path)
    parser.add_argument("--start", type=float, default=0.0)
    parser.add_argument("--duration", type=float, default=300.0)
    parser.add_argument("--name", default="trip")
    args = parser.parse_args(argv)
    credit = CREDIT.format(trip=args.trip.name, start=args.start, end=args.start + args.duration,
                           duration=args.duration, name=args.name)
    try:
        text = trip_scenario_toml(args.trip, start_s=args.start, duration_s=args.duration,
                                  name=args.name, credit=credit)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
