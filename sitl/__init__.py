"""A MAVLink-speaking stand-in for PX4 SITL, plus a virtual OptiTrack (NatNet)."""

__version__ = "0.1.0"
