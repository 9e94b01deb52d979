"""Single-observation latency: the exported ONNX policy (onnxruntime, 1 thread) vs the torch actor.

What is timed, per call, from a numpy observation (5,) to a numpy waypoint (3,) world ENU:

* onnx:  ``flightstack.planning.policy.OnnxPolicy.waypoint(obs)``: the flight stack's own 100 Hz path
  (copy into the bound input, one onnxruntime run writing the bound output, copy out); the
  clip, the actor and the rescaling to the waypoint box are all inside the graph.
* torch: the same computation in torch (1 thread, ``inference_mode``): clip, SB3's
  ``policy(obs, deterministic=True)`` (the actor as SB3 runs it, building its distribution
  object), rescale; tensor from numpy and back. A lean torch path (the MLP and tanh only) is
  timed too and printed for reference; the summary line compares the SB3 actor.

Both over the same 10,000 observations (random inside the bounds), after a warm-up, in the same
process. Model: ``--model MODEL.zip --policy POLICY.onnx`` (the pair exported from it), else the
bundled ``policies/`` policy if its source model is in ``models/``, else a stand-in SAC of the
paper's size (5 -> 128 -> 128 -> 64 -> 3) trained for 300 steps on the stand-in env and exported
here. Last line: ``onnx_median_us=<x> onnx_p99_us=<y> torch_median_us=<z> speedup=<r>``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime
import torch as th

from flightstack.core.config import MissionConfig
from flightstack.planning.policy import load_policy, read_contract
from policy_export.export import build_actor_module, export_policy
from policy_export.model_io import load_sac, read_model_info
from policy_export.standin import StandInPerchingEnv, train_standin_sac

ROOT = Path(__file__).resolve().parent.parent


def _pick_model(args: argparse.Namespace, tmp: Path) -> tuple[Path, Path, str]:
    if args.model and args.policy:
        return Path(args.model), Path(args.policy), "given"
    for onnx_path in sorted((ROOT / "policies").glob("*.onnx")):
        try:
            c = read_contract(onnx_path)
        except Exception:
            continue
        src = ROOT / "models" / str(c.provenance.get("model_file", ""))
        if src.is_file():
            return src, onnx_path, "bundled"
    model = train_standin_sac(300, seed=0, net_arch=(128, 128, 64))
    zp = tmp / "standin.zip"
    model.save(zp)
    out = tmp / "standin.onnx"
    export_policy(zp, out, config=MissionConfig(), command="benchmarks/policy_latency.py stand-in", seed=0,
                  env_factory=StandInPerchingEnv, rollout_episodes=1)
    return zp, out, "stand-in (paper-size MLP, 300 steps)"


def _time(fn, observations: np.ndarray, warmup: int) -> np.ndarray:
    n = len(observations)
    for i in range(warmup):
        fn(observations[i % n])
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        o = observations[i]
        t0 = clock()
        fn(o)
        out[i] = clock() - t0
    return out / 1000.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", help="SB3 model .zip (with --policy)")
    ap.add_argument("--policy", help="the ONNX policy exported from --model")
    ap.add_argument("--calls", type=int, default=10_000)
    ap.add_argument("--warmup", type=int, default=1_000)
    ap.add_argument("--json", action="store_true", help="also print a JSON line before the summary")
    args = ap.parse_args(argv)

    th.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        model_path, policy_path, source = _pick_model(args, Path(tmp))
        policy = load_policy(policy_path, threads=1)
        model = load_sac(read_model_info(model_path))
        c = policy.contract
        out_min, out_max = (np.asarray(v, float) for v in c.output_range[:2])
        actor = build_actor_module(model.policy, policy.obs_low, policy.obs_high, out_min, out_max)

    rng = np.random.default_rng(0)
    obs = rng.uniform(policy.obs_low, policy.obs_high, (args.calls, policy.n_obs)).astype(np.float32)

    def torch_call(o: np.ndarray) -> np.ndarray:
        with th.inference_mode():
            wp, _ = actor(th.from_numpy(o).unsqueeze(0))
        return wp[0].numpy().astype(np.float64)

    # the lean torch path (no SB3 distribution object): clip, latent_pi, mu, tanh, rescale
    pa = model.policy.actor
    lo_t, hi_t = th.as_tensor(policy.obs_low, dtype=th.float32), th.as_tensor(policy.obs_high, dtype=th.float32)
    scale_t = th.as_tensor((out_max - out_min) / 2, dtype=th.float32)
    off_t = th.as_tensor(out_min, dtype=th.float32) + scale_t

    def lean_torch_call(o: np.ndarray) -> np.ndarray:
        with th.inference_mode():
            x = th.minimum(th.maximum(th.from_numpy(o).unsqueeze(0), lo_t), hi_t)
            wp = th.tanh(pa.mu(pa.latent_pi(pa.extract_features(x, pa.features_extractor)))) * scale_t + off_t
        return wp[0].numpy().astype(np.float64)

    onnx_call = policy.waypoint
    # same answers before timing them
    for o in obs[:200]:
        assert np.max(np.abs(onnx_call(o) - torch_call(o))) <= 1e-5
        assert np.max(np.abs(onnx_call(o) - lean_torch_call(o))) <= 1e-5
    # interleave the two in blocks so load changes on this shared machine hit both alike
    t_onnx, t_torch, t_lean = [], [], []
    blocks = 10
    for b in range(blocks):
        part = obs[b::blocks]
        t_onnx.append(_time(onnx_call, part, args.warmup // blocks))
        t_torch.append(_time(torch_call, part, args.warmup // blocks))
        t_lean.append(_time(lean_torch_call, part, args.warmup // blocks))
    on, to, le = np.concatenate(t_onnx), np.concatenate(t_torch), np.concatenate(t_lean)
    onnx_med, onnx_p99 = float(np.median(on)), float(np.percentile(on, 99))
    torch_med, torch_p99 = float(np.median(to)), float(np.percentile(to, 99))
    arch = [m.out_features for m in model.policy.actor.latent_pi if hasattr(m, "out_features")]
    print(f"policy: {policy_path.name} ({source}); {c.algorithm}; actor 5 -> {' -> '.join(map(str, arch))} -> 3")
    print(f"calls: {len(on)} each (warm-up {args.warmup}), one observation per call, 1 thread each")
    print(f"onnxruntime {onnxruntime.__version__}: median {onnx_med:.2f} us, p99 {onnx_p99:.2f} us, "
          f"mean {on.mean():.2f} us (clip + actor + rescale in the graph, numpy in/out)")
    print(f"torch {th.__version__}: median {torch_med:.2f} us, p99 {torch_p99:.2f} us, mean {to.mean():.2f} us "
          f"(same computation, inference_mode)")
    print(f"torch, lean (no SB3 distribution object: latent_pi, mu, tanh): median {np.median(le):.2f} us, "
          f"p99 {np.percentile(le, 99):.2f} us (for reference; the summary compares the SB3 actor)")
    print(f"machine load average (1, 5, 15 min): {os.getloadavg()}; {os.cpu_count()} CPUs")
    if args.json:
        print(json.dumps({"onnx_median_us": onnx_med, "onnx_p99_us": onnx_p99, "torch_median_us": torch_med,
                          "torch_p99_us": torch_p99, "calls": int(len(on)), "policy": str(policy_path)}))
    print(f"onnx_median_us={onnx_med:.2f} onnx_p99_us={onnx_p99:.2f} torch_median_us={torch_med:.2f} "
          f"speedup={torch_med / onnx_med:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
