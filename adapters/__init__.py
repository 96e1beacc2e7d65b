"""Backbones (VLA policies). Importing this package registers them."""
from adapters import openvla  # noqa: F401
