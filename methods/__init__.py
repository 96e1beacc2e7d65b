"""Adaptation methods. Importing this package registers them."""
from methods import pseudoaction, supervised  # noqa: F401
