"""The simulated world: the PyBullet vehicle, branch and floor, the chain tether solver and
scripted fly-passes. One PyBullet client per world; no IO."""
