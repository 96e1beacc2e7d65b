"""The semi-supervised VLA adaptation benchmark harness."""
