"""Serving a trained policy over openpi's websocket protocol (``harness serve``)."""
