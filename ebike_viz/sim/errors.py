"""Errors of the simulator and the evaluator, each a one-line message::

    SimulationError(ValueError)     bad simulator input: rate, duration, fault, output
    └── ScenarioError               unknown scenario or a bad TOML profile (names the key)

The CLI prints the message and exits with code 2.
"""

from __future__ import annotations


class SimulationError(ValueError):
    """Input the simulator cannot use; the message says what and how to fix it."""


class ScenarioError(SimulationError):
    """An unknown scenario name or a scenario TOML file that cannot be used."""
