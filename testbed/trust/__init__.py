"""Beacon wire format and authentication, and the fault model."""
