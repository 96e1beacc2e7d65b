"""Simulator suites. Importing this package registers them without importing any simulator."""

from suites import calvin, dmc, libero, simpler  # noqa: F401
