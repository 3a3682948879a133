"""Typed input errors of the swarm network simulation (all ``ValueError`` subclasses)."""

from __future__ import annotations

from testbed.errors import TestbedError


class SwarmError(TestbedError):
    """Base class of every input error raised by :mod:`testbed.swarm`."""


class MobilityError(SwarmError):
    """A mobility parameter or query is invalid (bad box, speeds, or a time going backwards)."""


class NetworkError(SwarmError):
    """A network parameter or a send request is invalid (unknown node, bad size or rate)."""
