"""Adaptation methods. Importing this package registers them."""

from methods import fixmatch, idm, latent, meanteacher, pseudoaction, semivla, supervised, zeroshot  # noqa: F401
