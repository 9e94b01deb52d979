"""Path planning: the ONNX policy runtime, the open-loop rollout and the velocity optimiser
that times the waypoints."""
