"""Longitudinal dynamics, eq. (1), with a rider who pedals, coasts, brakes, leans and sways.

    M·a = F_p + F_b − F_roll − F_aero − M·g·sin ψ + F_m

F_p is the rider's pedal force: a PI speed tracker (the rider wants the
scenario's target speed) limited by force and power, pulsing at twice the
cadence, F_p = F̄·(1 − r·cos 2ϑ) with ϑ the crank angle.  F_b ≤ 0 is braking
when the wanted force is below the coast band.  F_roll = c_rr·M·g·cos ψ when
moving, F_aero = ½·ρ·C_dA·v².  The bike never rolls backwards: standing, the
rider holds it on the brakes.

The same loop integrates the rider's other states, all causal:

* lean θ_L: 2nd-order dynamics (ω_n = 2π·bandwidth, ζ = 0.8) towards the lean
  that balances the turn a look-ahead 2ζ/ω_n later, tan θ = −κ(s + v·τ)·v²·cψ/g
  (the rider sees the bend coming; θ > 0 leans right);
* sway amplitude A: critically damped 2nd-order lag of the effort F̄;
* crank rate ϑ̇: first-order lag towards the cadence (0 when not pedalling).

From standstill the rider pushes off with at least ``start_force_N`` until 1 m/s.

Every second derivative is held over the sample step (so v, θ̇_L, Ȧ and ϑ̇
are piecewise linear and s, θ_L, A, ϑ piecewise quadratic): the distance the
encoder sees and the acceleration and rates the IMU sees are consistent.

The loop can start from any :class:`RideState`, which lets the closed assist
loop re-run a window of the ride.  It is the simulator's only per-sample loop
and runs on plain floats.  docs/simulator.md, "Longitudinal dynamics".
"""

from __future__ import annotations

import math
from array import array
from dataclasses import astuple, dataclass

import numpy as np

from ebike_viz.frames import GRAVITY_MPS2
from ebike_viz.sim.route import Route
from ebike_viz.sim.scenario import RiderModel

#: Distance step of the slope and curvature tables used inside the loop, m.
TABLE_STEP_M = 0.05
LEAN_DAMPING = 0.8
SWAY_RATE_RADPS = 2.0  # sway amplitude follows the effort within about a second
CRANK_LAG_S = 0.3
PUSH_OFF_SPEED_MPS = 1.0


@dataclass(frozen=True, slots=True)
class RideState:
    """What the loop carries from one sample to the next (SI units)."""

    s: float = 0.0  # distance along the road
    v: float = 0.0  # speed
    integral: float = 0.0  # ∫ speed error dt of the rider's PI
    lean: float = 0.0  # θ_L
    lean_rate: float = 0.0
    sway: float = 0.0  # A, sway amplitude rad
    sway_rate: float = 0.0
    crank: float = math.pi / 4  # ϑ; a rider starts with the pedal forward
    crank_rate: float = 0.0


@dataclass(frozen=True, slots=True)
class Longitudinal:
    """Per sample: the state entering the sample and what acts during the step after it."""

    distance_m: np.ndarray  # s, rear-wheel contact point along the road
    speed_mps: np.ndarray  # v ≥ 0
    integral: np.ndarray
    lean_rad: np.ndarray  # θ_L
    lean_rate_radps: np.ndarray
    sway_rad: np.ndarray  # A
    sway_rate_radps: np.ndarray
    crank_rad: np.ndarray  # ϑ
    crank_rate_radps: np.ndarray
    accel_mps2: np.ndarray  # a = dv/dt over the step
    lean_accel_radps2: np.ndarray
    sway_accel_radps2: np.ndarray
    crank_accel_radps2: np.ndarray
    pedal_N: np.ndarray  # F_p ≥ 0, with the 2×cadence pulsing
    pedal_mean_N: np.ndarray  # F̄, the rider's effort before pulsing
    brake_N: np.ndarray  # F_b ≤ 0
    resistance_N: np.ndarray  # F_roll + F_aero ≥ 0
    motor_N: np.ndarray  # F_m applied
    end: RideState  # state after the last sample's step

    def __len__(self) -> int:
        return int(self.distance_m.size)

    def state_at(self, k: int) -> RideState:
        """The state entering sample ``k`` (``len(self)`` gives :attr:`end`)."""
        if k == len(self):
            return self.end
        return RideState(*(float(getattr(self, name)[k]) for name in _ARRAY_OF_STATE))


_ARRAY_OF_STATE = ("distance_m", "speed_mps", "integral", "lean_rad", "lean_rate_radps",
                   "sway_rad", "sway_rate_radps", "crank_rad", "crank_rate_radps")


@dataclass(frozen=True, slots=True)
class RoadTables:
    """sin ψ, cos ψ and κ on a uniform distance grid, for the loop's look-ups."""

    sin_slope: list[float]
    cos_slope: list[float]
    curvature: list[float]

    @classmethod
    def of(cls, route: Route, reach_m: float) -> RoadTables:
        grid = np.arange(0.0, reach_m + 2 * TABLE_STEP_M, TABLE_STEP_M)
        road = route.at(grid)
        return cls(np.sin(road.slope_rad).tolist(), np.cos(road.slope_rad).tolist(),
                   road.curvature_1pm.tolist())


def integrate(
    dt_s: float,
    target_mps: np.ndarray,
    tables: RoadTables,
    *,
    rider: RiderModel,
    mass_kg: float,
    rolling_coeff: float,
    cda_m2: float,
    air_density_kgpm3: float,
    motor_N: np.ndarray,
    start: RideState | None = None,
) -> Longitudinal:
    """Integrate eq. (1) and the rider's states over ``len(target_mps)`` steps of ``dt_s``."""
    n = len(target_mps)
    vt = np.asarray(target_mps, float).tolist()
    fm = np.asarray(motor_N, float).tolist()
    sin_tab, cos_tab, kappa_tab = tables.sin_slope, tables.cos_slope, tables.curvature
    last = len(sin_tab) - 1
    inv_step = 1.0 / TABLE_STEP_M
    h = float(dt_s)

    m, g = float(mass_kg), GRAVITY_MPS2
    kp, ki = rider.kp_per_s * m, rider.ki_per_s2 * m
    f_max, p_max = rider.max_force_N, rider.max_power_W
    band, brake_max = rider.coast_band_N, rider.max_brake_mps2 * m
    push, push_speed = rider.start_force_N, PUSH_OFF_SPEED_MPS
    ripple = rider.ripple
    crank_full = 2.0 * math.pi * rider.cadence_rpm / 60.0
    gear_v = rider.gear_speed_mps
    drag = 0.5 * air_density_kgpm3 * cda_m2
    crr_mg = rolling_coeff * m * g
    wn = 2.0 * math.pi * rider.lean_bandwidth_hz
    wn2, lean_damp = wn * wn, 2.0 * LEAN_DAMPING * wn
    look_ahead = 2.0 * LEAN_DAMPING / wn
    ws2, sway_damp = SWAY_RATE_RADPS**2, 2.0 * SWAY_RATE_RADPS
    sway_gain = math.radians(rider.sway_deg) / rider.sway_force_N
    sway_cap = 2.0 * math.radians(rider.sway_deg)

    cols = [array("d", bytes(8 * n)) for _ in range(17)]  # zeros; numpy views them for free
    (o_s, o_v, o_i, o_l, o_lr, o_w, o_wr, o_c, o_cr, o_a, o_la, o_wa, o_ca,
     o_fp, o_fbar, o_fb, o_res) = cols
    s, v, integral, lean, lean_rate, sway, sway_rate, crank, crank_rate = astuple(
        start or RideState()
    )
    for k in range(n):
        j = int(s * inv_step)
        j = j if j < last else last
        sin_p, cos_p = sin_tab[j], cos_tab[j]
        error = vt[k] - v
        if vt[k] <= 0.0 and v <= 0.0:
            integral = 0.0  # standing: the rider lets go of the effort
        want = kp * error + ki * integral
        if vt[k] > 0.0 and v < push_speed and want < push:
            want = push  # push off from standstill with a firm stroke
        pedal_mean = brake = 0.0
        if want > 0.0:
            limit = p_max / (v if v > 0.5 else 0.5)
            limit = limit if limit < f_max else f_max
            if want > limit:
                pedal_mean = limit
                if error > 0.0:  # anti-windup: stop integrating against the limit
                    error = 0.0
            else:
                pedal_mean = want
        elif want < -band and v > 0.0:
            brake = want if want > -brake_max else -brake_max
        if pedal_mean > 0.0:
            ratio = v / gear_v
            cadence = crank_full * (0.35 if ratio < 0.35 else (ratio if ratio < 1.0 else 1.0))
        else:
            cadence = 0.0
        crank_acc = (cadence - crank_rate) / CRANK_LAG_S
        pedal = pedal_mean * (1.0 - ripple * math.cos(2.0 * crank))
        resistance = (crr_mg * cos_p + drag * v * v) if v > 0.0 else 0.0
        a = (pedal + brake + fm[k] - resistance - m * g * sin_p) / m
        if v <= 0.0 and a < 0.0:
            a = 0.0  # held on the brakes, never rolls back
        elif v + a * h < 0.0:
            a = -v / h  # stops within this step
        ja = int((s + v * look_ahead) * inv_step)
        kappa = kappa_tab[ja if ja < last else last]
        balance = math.atan(-kappa * v * v * cos_p / g)
        lean_acc = wn2 * (balance - lean) - lean_damp * lean_rate
        amp = sway_gain * pedal_mean
        sway_acc = ws2 * ((amp if amp < sway_cap else sway_cap) - sway) - sway_damp * sway_rate

        o_s[k], o_v[k], o_i[k], o_l[k], o_lr[k] = s, v, integral, lean, lean_rate
        o_w[k], o_wr[k], o_c[k], o_cr[k] = sway, sway_rate, crank, crank_rate
        o_a[k], o_la[k], o_wa[k], o_ca[k] = a, lean_acc, sway_acc, crank_acc
        o_fp[k], o_fbar[k], o_fb[k], o_res[k] = pedal, pedal_mean, brake, resistance

        s += (v + 0.5 * a * h) * h
        v += a * h
        if v < 0.0:
            v = 0.0
        integral += error * h
        lean += (lean_rate + 0.5 * lean_acc * h) * h
        lean_rate += lean_acc * h
        sway += (sway_rate + 0.5 * sway_acc * h) * h
        sway_rate += sway_acc * h
        crank += (crank_rate + 0.5 * crank_acc * h) * h
        crank_rate += crank_acc * h
    arrays = [np.frombuffer(c, np.float64) for c in cols]
    end = RideState(s, v, integral, lean, lean_rate, sway, sway_rate, crank, crank_rate)
    return _longitudinal([*arrays, np.asarray(motor_N, float).copy()], end)


def concat(parts: list[Longitudinal]) -> Longitudinal:
    """Join consecutive windows of one ride."""
    names = [f for f in Longitudinal.__slots__ if f != "end"]
    return _longitudinal([np.concatenate([getattr(p, f) for p in parts]) for f in names],
                         parts[-1].end)


def head(ride: Longitudinal, k: int) -> Longitudinal:
    """The first ``k`` samples of ``ride`` (its end state is the state entering sample ``k``)."""
    names = [f for f in Longitudinal.__slots__ if f != "end"]
    return _longitudinal([getattr(ride, f)[:k] for f in names], ride.state_at(k))


def _longitudinal(arrays: list[np.ndarray], end: RideState) -> Longitudinal:
    """A :class:`Longitudinal` from its per-sample arrays, in field order, and its end state."""
    names = [f for f in Longitudinal.__slots__ if f != "end"]
    return Longitudinal(**dict(zip(names, arrays, strict=True)), end=end)
