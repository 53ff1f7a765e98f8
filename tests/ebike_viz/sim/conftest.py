"""Short simulated rides shared by the simulator's tests (each generated once)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from ebike_viz.sim import Simulation, simulate
from firmware_bridge.decoders import Telemetry
from firmware_bridge.decoders.ebike_v1 import EbikeV1Decoder, FrameCounters
from firmware_bridge.samples import EstimateSamples, SensorSamples


@dataclass
class Decoded:
    stream: EbikeV1Decoder
    samples: SensorSamples
    estimates: EstimateSamples
    parts: list[Telemetry]
    pending: int  # size of an unterminated last frame at flush

    @property
    def counters(self) -> FrameCounters:
        return self.stream.counters


def decode(data: bytes, *, mount: str = "+x,+y,+z", chunk: int = 4096) -> Decoded:
    """Feed ``data`` through the bridge in reads of ``chunk`` bytes, as a port would deliver it."""
    stream = EbikeV1Decoder(mount=mount)
    parts = [stream.feed(data[i : i + chunk]) for i in range(0, len(data), chunk)]
    pending = stream.flush()
    return Decoded(stream, SensorSamples.concat([p.samples for p in parts]),
                   EstimateSamples.concat([p.estimates for p in parts]), parts, pending)


@pytest.fixture(scope="session")
def paper_observer() -> Simulation:
    """20 s of the paper ride, the firmware running the observer and the assist."""
    return simulate("paper", duration_s=20, seed=3)


@pytest.fixture(scope="session")
def paper_off() -> Simulation:
    return simulate("paper", duration_s=20, seed=3, assist_mode="off")


def applied_from_command(command_N: np.ndarray) -> np.ndarray:
    """What the firmware applies one sample later, at the wire's 0.1 N."""
    out = np.zeros_like(command_N)
    out[1:] = np.rint(command_N[:-1] * 10.0) / 10.0
    return out
