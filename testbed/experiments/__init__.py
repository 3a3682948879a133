"""Experiments: flights, the paper replay and studies built from the testbed's pieces."""
