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

from ebike_viz.errors import ScenarioError, SimulationError
from ebike_viz.sim.command import (
    Simulation,
    compare_assist,
    run_simulate,
    simulate,
    truth_path_for,
)
from ebike_viz.sim.faults import FaultReport, FaultSpec, parse_faults
from ebike_viz.sim.ride import ASSIST_MODES, SimulatedRide, simulate_ride
from ebike_viz.sim.scenario import Scenario, builtin_names, load_scenario
from ebike_viz.sim.truth import Truth, read_truth_csv, write_truth_csv

__all__ = [
    "ASSIST_MODES",
    "FaultReport",
    "FaultSpec",
    "Scenario",
    "ScenarioError",
    "SimulatedRide",
    "Simulation",
    "SimulationError",
    "Truth",
    "builtin_names",
    "compare_assist",
    "load_scenario",
    "parse_faults",
    "read_truth_csv",
    "run_simulate",
    "simulate",
    "simulate_ride",
    "truth_path_for",
    "write_truth_csv",
]
