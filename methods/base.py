"""Moved to ``harness.api.method`` (the method contract is part of the plug-in contract); kept so plug-ins
written against this path still import."""

from harness.api.method import *  # noqa: F403
