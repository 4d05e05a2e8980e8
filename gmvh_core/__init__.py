"""gmvh core: recordings, simulation, tracking, learning and analysis (no viewer code)."""

__version__ = "0.1.0"
