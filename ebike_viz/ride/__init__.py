"""What flows from the pipeline to its outputs, and the pure derivations every output needs.

    block        RideBlock (one pipeline step) and RideEvent
    align        the device's own estimates matched to the samples they were computed from
    table        a block as the per-sample export table (the CSV columns, which Rerun plots too)
    track        dead reckoning: the bike's path from speed, yaw rate and pitch
    link_health  samples, lost and bad frames per second of ride

No I/O, no rerun: sinks (``ebike_viz.sinks``) turn these into files and views.
"""

from ebike_viz.ride.block import RideBlock, RideEvent

__all__ = ["RideBlock", "RideEvent"]
