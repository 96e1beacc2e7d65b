"""Backbones (VLA policies) and PEFT strategies. Importing this package registers them."""

from adapters import continuous, gr00t, openvla, peft_strategies, remote  # noqa: F401
