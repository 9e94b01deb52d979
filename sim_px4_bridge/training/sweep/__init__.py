"""``perch-sweep``: robustness sweeps over tether length and weight mass, in five parts.

* ``grid``: the cells (the paper's percentages of the nominal tether and weight) and the seeds;
* ``runner``: one episode, one (agent, cell), the agents' policies: what a worker runs;
* ``executors``: this process, a process pool, or Ray;
* ``schedule``: which tasks run in which world (``--set``, the models' recorded sets), resuming;
* ``store``: the episode log, the summary table, the promising ranges;
* ``figures``: the figures drawn from the store;
* ``cli``: the command (``perch-sweep`` and ``python -m sim_px4_bridge.training.sweep``).
"""

from sim_px4_bridge.training.sweep.cli import main

__all__ = ["main"]
