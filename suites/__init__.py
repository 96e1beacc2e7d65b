"""Simulator suites. Importing this package registers them without importing any simulator."""

from suites import calvin, dmc, libero, libero_real, simpler  # noqa: F401
