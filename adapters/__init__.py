"""Backbones (VLA policies) and PEFT strategies. Importing this package registers them."""
from adapters import continuous, openvla, peft_strategies  # noqa: F401
