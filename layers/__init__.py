"""layers: a Zenoh-distributed, three-layer decision-making system for a service robot (filterPOMDP, H-POMDP)."""

__version__ = "0.2.0"
