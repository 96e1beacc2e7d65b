"""Tracking: the MLflow store (runs, metrics, artifacts), provenance, and moving runs between stores."""
