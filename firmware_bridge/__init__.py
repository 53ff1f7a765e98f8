"""The bike's link: bytes off the USB serial port to typed SI samples, recordings, replay.

Knows nothing of the observer or Rerun (those live in :mod:`ebike_viz`).
"""
