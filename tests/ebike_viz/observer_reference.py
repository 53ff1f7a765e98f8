"""Independent references for observer tests: the paper's continuous observer, term by term.

Nothing here shares code with ebike_viz.estimators.paper beyond the gains under test:
the derivative is eq. (11) written with A, L = L_Ω + L̄, C, û and v̂ exactly as
section III–IV print them (C in its restructured, consistent form).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ebike_viz.frames import GRAVITY_MPS2, paper_accel, paper_gyro, world_from_bike

C_MATRIX = np.array(
    [[1, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 1, -1, 0], [0, 0, 0, 0, 1]], dtype=float
)


def omega_matrix(w: np.ndarray) -> np.ndarray:
    """Ω of eq. (4)."""
    return np.array([[0, w[2], -w[1]], [-w[2], 0, w[0]], [w[1], -w[0], 0]], dtype=float)


def continuous_observer(gains, a_s: np.ndarray, w: np.ndarray, v: float):
    """x ↦ ẋ of eq. (11) for held inputs a_s (paper frame), ω, wheel speed v."""
    alpha, ell = gains.alpha, gains.ell
    Om = omega_matrix(w)
    A = np.zeros((5, 5))
    A[:3, :3] = Om
    A[3, 2], A[3, 3] = alpha, -alpha
    A[4, 2] = 1.0
    a_cz = ell * w[0] ** 2
    u = np.array([0, 0, 0, -alpha * a_s[2] + alpha * a_cz, -a_s[2] + a_cz])
    v_hat = np.array([0.0, v * w[0], a_cz, 0.0])
    y = np.array([*a_s, v])
    L_omega = np.zeros((5, 4))
    L_omega[:3, :3] = -Om
    L = L_omega + gains.L_bar
    return lambda x: A @ x + u + L @ (C_MATRIX @ x + v_hat - y)


def rk4_observer(chunk, gains, x0: np.ndarray, *, substeps: int = 100) -> np.ndarray:
    """Fine-step RK4 of eq. (11), each sample's inputs held over the interval ending at it."""
    a_s = paper_accel(chunk.accel_mps2)
    om = paper_gyro(chunk.gyro_radps)
    x = np.array(x0, float)
    out = [x.copy()]
    for k in range(1, len(chunk.time_ns)):
        f = continuous_observer(gains, a_s[k], om[k], float(chunk.wheel_speed_mps[k]))
        dt = (int(chunk.time_ns[k]) - int(chunk.time_ns[k - 1])) * 1e-9 / substeps
        for _ in range(substeps):
            k1 = f(x)
            k2 = f(x + dt / 2 * k1)
            k3 = f(x + dt / 2 * k2)
            k4 = f(x + dt * k3)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.array(out)


def chunk_of(time_ns, accel, gyro, speed, segment=None) -> SimpleNamespace:
    n = len(time_ns)
    return SimpleNamespace(
        time_ns=np.asarray(time_ns, np.int64),
        segment=np.zeros(n, np.int64) if segment is None else np.asarray(segment),
        accel_mps2=np.broadcast_to(np.asarray(accel, float), (n, 3)).copy(),
        gyro_radps=np.broadcast_to(np.asarray(gyro, float), (n, 3)).copy(),
        wheel_speed_mps=np.broadcast_to(np.asarray(speed, float), (n,)).copy(),
        status=np.zeros(n, np.uint8),
    )


def slice_chunk(chunk, sl) -> SimpleNamespace:
    return SimpleNamespace(**{k: v[sl] for k, v in vars(chunk).items()})


def still_specific_force(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Bike-frame specific force of a bike at rest with this attitude: R^T·(0, 0, +g)."""
    R = world_from_bike(roll_rad, pitch_rad, 0.0)
    return R.T @ np.array([0.0, 0.0, GRAVITY_MPS2])


def random_ride(rng: np.random.Generator, n: int, *, step_us=(5000,)) -> SimpleNamespace:
    """Noisy but plausible inputs (not physics): for equivalence tests only."""
    t = np.cumsum(rng.choice(np.asarray(step_us), n)) * 1000
    accel = np.array([0.3, 0.1, GRAVITY_MPS2]) + rng.normal(0, 0.8, (n, 3))
    gyro = rng.normal(0, 0.3, (n, 3))
    speed = np.clip(5 + np.cumsum(rng.normal(0, 0.02, n)), 0, None)
    return chunk_of(t, accel, gyro, speed)
