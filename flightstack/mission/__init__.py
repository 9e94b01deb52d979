"""The mission: the runner (the one IO loop), the pure transition table, the per-phase deciders,
the descent law, the closed-loop approach, health monitors and the preflight checks."""
