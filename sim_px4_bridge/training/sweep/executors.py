"""Where a sweep's cells run: in this process, a local process pool, or Ray.

Why both: a pool uses one machine's cores with nothing to install; Ray (``--ray local`` starts one
in this process, ``--ray ADDRESS`` joins a cluster) spreads the same cells over many machines.
The same ``runner.run_cell`` runs in all of them, and a cell's result does not depend on where it
ran (its seeds come from the cell alone), so the executors differ in speed only.
"""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable

from sim_px4_bridge.training.sweep.runner import run_cell

__all__ = ["run_pool", "run_ray"]


def run_pool(tasks: list[dict], workers: int, on_result: Callable[[dict], None],
             fn: Callable[[dict], Any] = run_cell) -> None:
    """Serial for ``workers`` <= 1, else a spawn-started process pool; results as they finish.
    ``fn`` (a sweep cell by default; ``perch-campaign`` passes its training run) must not raise."""
    if workers <= 1:
        for t in tasks:
            on_result(fn(t))
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        futs = [ex.submit(fn, t) for t in tasks]
        for f in as_completed(futs):
            on_result(f.result())  # fn catches its own errors: a failed cell never stops the sweep


def run_ray(tasks: list[dict], address: str, workers: int, on_result: Callable[[dict], None],
            fn: Callable[[dict], Any] = run_cell) -> None:
    """On Ray: ``address`` "local" starts one here (``workers`` CPUs), else joins that cluster."""
    import ray  # the optional [train] dependency: only a Ray sweep needs it

    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(fn)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for d in done:
                on_result(ray.get(d))
    finally:
        if started:
            ray.shutdown()
