"""Moved to ``harness.api.ssl`` (the pseudo-label helpers is part of the plug-in contract); kept so plug-ins
written against this path still import."""

from harness.api.ssl import *  # noqa: F403
