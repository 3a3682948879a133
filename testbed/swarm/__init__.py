"""The UAV swarm's mobility and 802.11 network, simulated on SimPy.

- :mod:`~testbed.swarm.mobility`: 3-D random waypoint with a stationary start (Navidi & Camp).
- :mod:`~testbed.swarm.timing`: 802.11a interframe spaces and airtime (integer ns).
- :mod:`~testbed.swarm.phy`: the shared medium — per-packet shadowing, carrier sense, SINR.
- :mod:`~testbed.swarm.mac`: the 802.11 DCF of one node (event-driven backoff with freezing).
- :mod:`~testbed.swarm.network`: nodes, queues, packet records, the upper-layer API.
- :mod:`~testbed.swarm.beacons`: beacon load at the beacon module's adaptive interval.
- :mod:`~testbed.swarm.study`, :mod:`~testbed.swarm.simulation` and :mod:`~testbed.swarm.methods`:
  the EC study's run (swarm, paths, schedule), the shared network simulation of one method,
  and one strategy class per EC method.
- :mod:`~testbed.swarm.bianchi` and :mod:`~testbed.swarm.saturation`: Bianchi's saturation
  model and the saturated scenario that validates the MAC against it.
"""

from testbed.swarm.beacons import BeaconService, SwarmBeacon
from testbed.swarm.mobility import RandomWaypoint, RandomWaypointConfig, StaticPositions
from testbed.swarm.network import BROADCAST, Delivery, Network, NetworkConfig, Packet
from testbed.swarm.phy import PhyConfig
from testbed.swarm.timing import Dot11aTiming

__all__ = [
    "BROADCAST",
    "BeaconService",
    "Delivery",
    "Dot11aTiming",
    "Network",
    "NetworkConfig",
    "Packet",
    "PhyConfig",
    "RandomWaypoint",
    "RandomWaypointConfig",
    "StaticPositions",
    "SwarmBeacon",
]
