"""lkbench: a lane-keeping-with-traffic benchmark on highway-env."""

__version__ = "0.1.0"
