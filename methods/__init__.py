"""Adaptation methods. Importing this package registers them."""
from methods import fixmatch, meanteacher, pseudoaction, semivla, supervised  # noqa: F401
