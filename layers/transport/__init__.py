"""Transport: the only code that imports zenoh or mcap.

messages (every message type), codec (JSON, JSON Schema), keyexpr (key matching), registry
(key -> type and QoS), bus (Bus protocol, DiagnosticCounters, MemoryBus), zenoh_bus (ZenohBus,
router, config), recorder (MCAP writer), replay (ReplayBus).
"""
