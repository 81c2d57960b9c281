"""Fusion service: votes across the live classifiers and tracks the fused objects."""
