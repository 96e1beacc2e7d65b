"""Moved to ``harness.api.suite`` (the suite contract is part of the plug-in contract); kept so plug-ins
written against this path still import."""

from harness.api.suite import *  # noqa: F403
