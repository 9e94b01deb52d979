"""What every package shares, and nothing else: the mission config schema and its overrides,
frames, wrap counting, the PX4 parameter table, errors, the policy contract and the wire formats
(mocap samples, the simulation clock, loopback Zenoh configs). Pure: no IO beyond parsing, so the
simulator and the training code import it without pulling in the onboard application."""
