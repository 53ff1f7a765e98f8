"""Where a ride goes: the Rerun viewer or an .rrd file, and a CSV table."""
