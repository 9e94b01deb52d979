"""The PX4 emulation: the PX4-like control cascade (and its compiled kernels), the commander-like
mode and arming logic, and the MAVLink endpoint that speaks to MAVSDK as PX4 SITL does."""
