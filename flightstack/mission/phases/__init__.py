"""The mission's per-phase deciders: pure, one module per phase, each tested without asyncio.

A decider sees one step's ``flightstack.mission.inputs.StepInputs`` and returns a
``phases.output.PhaseOutput`` (the event and its reason, the hold, log records); the runner
(``flightstack.mission.runner``) gathers the inputs, fires the events through the one transition
table (``flightstack.mission.state_machine``) and does all the IO. No decider holds an adapter,
reads a clock or sends anything.

* ``takeoff``: pre-stream, the launch's timing, the climb to the start point, settled or timed out;
  whether the vehicle has left the stand.
* ``approach``: the open-loop path and the closed-loop policy, each to PATH_DONE and its hold.
* ``wrapping``: the wrap count, the settle and the move to the descent entry, the wrap timeout.
* ``descent``: the attitude-tension law under the tether watch (slip, sink), to its end criterion.
* ``abort``: the stop request and the lost link that abort any phase; how the mission ends.
* ``health_checks``: the mocap, link, offboard and tracking checks the flying phases share.
* ``output`` (the decider contract) and ``motion`` (straight-line setpoint moves).
"""
