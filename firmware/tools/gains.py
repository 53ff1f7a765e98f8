"""Print the observer's gains and its exact fixed-step discretisation as numbers.

    .venv/bin/python firmware/tools/gains.py                 # defaults at 100, 200, 1000 Hz
    .venv/bin/python firmware/tools/gains.py --rates 250 --alpha 1 --pole-radius 0.8

The output is the Markdown pasted into docs/firmware.md.  For a step h and the
inputs of sample k held over the interval before it (docs/observer.md, section 5):

    z_k = Φz·z_{k−1} + Γz·w_k                       z = [ĝ3, â_lpf, v̂], w = [ω2·m1 − ω1·m2, m3, v]
    y_k = Φy·y_{k−1} + Γy·c_k + b1·(P1·z_{k−1} + Q1·w_k) + b2·(P2·z_{k−1} + Q2·w_k)
                                                    y = [ĝ1, ĝ2], b = [−ω2, ω1], P, Q 2×3

with c = [ω3·m2 − ω2·m3, −ω3·m1 + ω1·m3] − L̄a·[m1, m2].  These physical-coordinate
matrices come from one matrix exponential of the augmented system (scipy), independently
of the modal form the C code uses; tests/firmware/test_vectors.py checks that they agree.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.linalg import expm

from ebike_viz.estimators.paper import design_gains


def discretise(gains: object, h: float) -> dict[str, np.ndarray]:
    """Φz, Γz, Φy, Γy, P1, Q1, P2, Q2 for a step of ``h`` seconds (see the module docstring)."""
    F, Gb, La = gains.F, gains.Gb, gains.La
    # augmented state [y (2), z (3), w (3), c (2)]; w and c held over the step
    out: dict[str, np.ndarray] = {}
    for which in (0, 1, 2):  # b = 0, e1, e2
        A = np.zeros((10, 10))
        A[0:2, 0:2] = La
        A[0:2, 8:10] = np.eye(2)
        A[2:5, 2:5] = F
        A[2:5, 5:8] = Gb
        if which:
            A[which - 1, 3] = 1.0  # ẏ_i += b_i·â_lpf, â_lpf = z[1]
        E = expm(A * h)
        if which == 0:
            out["Phi_z"], out["Gamma_z"] = E[2:5, 2:5], E[2:5, 5:8]
            out["Phi_y"], out["Gamma_y"] = E[0:2, 0:2], E[0:2, 8:10]
            base = E
        else:
            # the response to b_i·â_lpf reaches both ĝ1 and ĝ2 (L̄a couples them): 2×3 each
            out[f"P{which}"] = (E - base)[0:2, 2:5]
            out[f"Q{which}"] = (E - base)[0:2, 5:8]
    return out


def _matrix(name: str, m: np.ndarray) -> list[str]:
    m = np.atleast_2d(m) + 0.0  # no "-0"
    rows = ["[" + ", ".join(f"{v: .10g}" for v in row) + "]" for row in m]
    lines = [f"    {name} = [{rows[0]}"]
    lines += [f"    {' ' * len(name)}    {r}" for r in rows[1:]]
    lines[-1] += "]"
    return lines


def report(alpha: float, pole_radius: float, ell: float, rates: list[float]) -> str:
    g = design_gains(alpha, pole_radius, ell)
    lines = [f"Gains for α = {alpha:g} rad/s, ω_o = {pole_radius:g} rad/s, ℓ = {ell:g} m:", ""]
    for name, m in (("L̄a", g.La), ("L̄b", g.Lb), ("F", g.F), ("Gb", g.Gb)):
        lines += _matrix(name, m)
    lines.append(f"    eig F = {g.mu_r:.10g}, {g.mu_c.real:.10g} ± {g.mu_c.imag:.10g}j; "
                 f"eig L̄a = {g.nu.real:.10g} ± {g.nu.imag:.10g}j")
    for rate in rates:
        h = 1.0 / rate
        d = discretise(g, h)
        lines += ["", f"{rate:g} Hz (h = {h * 1e6:g} µs):", ""]
        for name in ("Phi_z", "Gamma_z", "Phi_y", "Gamma_y", "P1", "Q1", "P2", "Q2"):
            lines += _matrix(name, d[name])
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--alpha", type=float, default=1.0, help="α, rad/s")
    parser.add_argument("--pole-radius", type=float, default=1.0, help="ω_o, rad/s")
    parser.add_argument("--ell", type=float, default=0.5, help="ℓ, m (enters only â_c)")
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 200.0, 1000.0])
    args = parser.parse_args(argv)
    print(report(args.alpha, args.pole_radius, args.ell, args.rates), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
