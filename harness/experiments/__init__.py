"""Experiments: building and running one cell, the presets (one per table of the paper), sweeps of them,
and the headroom verdict."""
