"""The onboard application: the ``flightstack`` command and the composition root that wires
adapters, planning and the mission runner together. The only place that knows all of them."""
