"""Ride simulator: physics, sensors and firmware of a torque-sensorless power-assist e-bike.

Without a bike on the desk everything runs on a simulated stream.  The
simulator is physics, not the observer's model run backwards: the IMU signals
are the derivatives of a 3-D trajectory (lever arm, lean, sway, road
vibration), so every approximation the paper makes shows up as estimation
error.  docs/simulator.md has the models and the math.

Layers (each module is pure numpy/scipy except :mod:`outputs` and :mod:`command`)::

    scenario   TOML profiles: target speed, route, rider, vehicle, sensors
    route      smooth curvature κ(s) and slope ψ(s)
    dynamics   eq. (1) with the rider (PI, pedal pulsing, braking, lean, sway)
    kinematics rigid-body attitude, body rates and specific force at the IMU
    sensors    IMU noise, vibration, bumps, bias, quantisation; wheel encoder
    ride       the simulated firmware and the closed assist loop
    wire       SENSOR/ESTIMATE/HELLO/LOG frames as the bike sends them
    faults     dropped frames, bit flips, garbage, truncation, wrap, reboot, disconnect
    truth      the ground-truth CSV
    outputs    .bin, .mcap, live pty and TCP
    command    simulate() and run_simulate() for the CLI
    trips      scenario profiles from recorded 1 Hz rides
"""

from __future__ import annotations

import importlib
from typing import Any

from ebike_viz.errors import ScenarioError, SimulationError

#: Public names → their module.  Imported on first use: ``import ebike_viz.sim.truth`` (a
#: replay's evaluate) must not load the live outputs, which need POSIX-only modules.
_LAZY = {
    "Simulation": "command", "compare_assist": "command", "run_simulate": "command",
    "simulate": "command", "truth_path_for": "command",
    "FaultReport": "faults", "FaultSpec": "faults", "parse_faults": "faults",
    "ASSIST_MODES": "ride", "SimulatedRide": "ride", "simulate_ride": "ride",
    "Scenario": "scenario", "builtin_names": "scenario", "load_scenario": "scenario",
    "Truth": "truth", "read_truth_csv": "truth", "write_truth_csv": "truth",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'ebike_viz.sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"ebike_viz.sim.{module}"), name)
    globals()[name] = value
    return value


__all__ = ["ScenarioError", "SimulationError", *sorted(_LAZY)]
