"""Shadow-mode sensor fusion, Rerun views and the app for torque-sensorless power-assist e-bikes.

Depends on :mod:`firmware_bridge` (bytes to SI samples); never the reverse.
"""
