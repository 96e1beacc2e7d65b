"""Backbones (VLA policies). Importing this package registers them."""
from adapters import continuous, openvla  # noqa: F401
