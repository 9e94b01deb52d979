"""IO adapters of the onboard stack: the vehicle (MAVSDK), the mocap ingest (Zenoh) and its
per-body estimators, the flight log (MCAP) and the clocks. Each hides one transport."""
