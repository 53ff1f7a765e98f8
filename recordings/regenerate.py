"""Regenerate the example rides in this folder (run from anywhere).

    .venv/bin/python recordings/regenerate.py

Each ride is ``run_simulate`` — what ``ebike-viz simulate`` calls — with the
arguments below; the README lists the equivalent command lines.  The raw
streams are identical on every run (seeded); the MCAP files differ only in
their recording start times.
"""

from __future__ import annotations

from pathlib import Path

from ebike_viz.sim import run_simulate

HERE = Path(__file__).resolve().parent

RIDES = {
    "paper": dict(scenario="paper", rate_hz=100, seed=1, assist_mode="observer",
                  out="paper.mcap"),
    "paper-noassist": dict(scenario="paper", rate_hz=100, seed=1, assist_mode="off",
                           out="paper-noassist.mcap"),
    "commute-faults": dict(scenario="commute", rate_hz=100, seed=4, duration_s=180,
                           assist_mode="observer", out="commute-faults.bin",
                           faults=["drop=0.005,flip=2e-6,garbage,reboot=70,disconnect=120"]),
}


def main() -> None:
    for name, ride in RIDES.items():
        args = dict(ride)
        out = HERE / args.pop("out")
        truth = HERE / f"{name}.truth.csv.gz"
        run_simulate(args.pop("scenario"), out=out, truth=truth, force=True, **args)


if __name__ == "__main__":
    main()
