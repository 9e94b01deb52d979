"""The mission: the runner (the one IO loop) and what starts its steps (``tickers``), the pure
transition table, the per-phase deciders (``phases``) and what they see (``inputs``), the descent
law, the closed-loop approach, health monitors and the preflight checks."""
