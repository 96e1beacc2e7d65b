"""Moved to ``harness.api.backbone`` (the Backbone contract is part of the plug-in contract); kept so plug-ins
written against this path still import."""

from harness.api.backbone import *  # noqa: F403
