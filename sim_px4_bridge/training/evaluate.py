"""``perch-eval``: evaluate a policy in ``PerchingEnv`` from random starts; last line one JSON record.

    perch-eval --policy models/sacfd_AA-.zip [--episodes 10] [--seed 0] [--config FILE] [--nominal-start]
               [--set SECTION.KEY=VALUE ...]

``--set`` changes mission-config values as perch-train's does: evaluate a model in the config it
was trained with (its card's ``sets``, e.g. ``--set sim.tether_max_joint_rate_radps=60``).

Success (issue 3): w >= 1 and the weight still wrapped at the episode's end (the final w, not its
peak, is >= 1, with no collision). ``two_wrap_rate``: final w >= 2. Episode k is reset with seed
``seed + k`` and actions are deterministic, so the same seed gives the same episodes.

Policies: an SB3 zip (SAC/SACfD), or an ONNX file through ``load_policy`` below, the one hook the
policy-export work plugs into (``flightstack.planning.policy.load_policy`` returns an object with SB3's
``predict``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

Predict = Callable[[np.ndarray], np.ndarray]


def uniform_actions(rng: np.random.Generator) -> Predict:
    """``obs -> action``: uniform over the action box [-1, 1]^3 from ``rng`` (the random reference
    of perch-eval and perch-sweep; each caller owns how its generator is seeded)."""
    return lambda obs: rng.uniform(-1.0, 1.0, 3).astype(np.float32)


def load_policy(path: str | Path, config: Any = None) -> Predict:
    """``obs -> action in [-1, 1]^3`` for an SB3 ``.zip`` or an ``.onnx`` policy, or ``random``:
    uniform actions from ``numpy.random.default_rng(0)`` (the reference every trained agent must
    beat; a fresh generator per call, so the same seed gives the same episodes)."""
    if str(path) == "random":
        return uniform_actions(np.random.default_rng(0))
    path = Path(path)
    if path.suffix == ".onnx":
        from flightstack.planning.policy import load_policy as load_onnx  # the policy-export worker's loader

        pol = load_onnx(path, config)
        return lambda obs: np.asarray(pol.predict(obs, deterministic=True)[0], dtype=np.float32)
    import torch
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    model = SAC.load(str(path), device="cpu")
    return lambda obs: model.predict(obs, deterministic=True)[0]


RUN_RECORDS = ("run.json",)  # perch-train's record; a model card is ``<stem>.json`` beside the model


def recorded_sets(path: str | Path, sections: tuple[str, ...] = ("sim",)) -> tuple[dict[str, dict[str, Any]], str | None]:
    """The ``--set`` overrides of ``sections`` that the policy's training run recorded, and where.

    Why: a model flown in a world configured otherwise than the one it learnt in (e.g. without the
    tether joint-rate clamp, ``sim.tether_max_joint_rate_radps``) is measured in the wrong world.
    perch-train writes its ``--set`` values into ``run.json`` as ``"sets"``; a committed model's
    card is ``<stem>.json`` beside it (as ``policy_export.model_io.read_run_info`` looks them up),
    a checkpoint's run record is one folder up, and an exported ONNX file carries the run record's
    small entries in its contract (``provenance["run"]``). The first record found is the answer,
    even when it holds no ``"sets"`` (then ``{}``): a card does not fall through to another run's
    record. Only ``sections`` are returned ([sim] by default: the world's numerics, which the
    tether and weight cells of a sweep must not inherit).
    """
    p = Path(path)
    if str(path) == "baseline" or not p.is_file():
        return {}, None
    cands = [p.with_suffix(".json"), *(p.parent / n for n in RUN_RECORDS)]
    if p.parent.name == "checkpoints":
        cands += [p.parent.parent / n for n in RUN_RECORDS]
    rec: Any = None
    where: str | None = None
    for c in cands:
        if c.is_file() and c.resolve() != p.resolve():
            try:
                rec = json.loads(c.read_text(encoding="utf-8"))
            except (OSError, ValueError) as e:
                raise SystemExit(f"{c}: run record is not valid JSON ({e})") from None
            where = str(c)
            break
    if rec is None and p.suffix == ".onnx":
        from flightstack.planning.policy import read_contract

        rec, where = read_contract(p).provenance.get("run") or {}, f"{p} [provenance.run]"
    if not isinstance(rec, dict):
        return {}, where
    sets = rec.get("sets") or {}
    return {k: dict(v) for k, v in sets.items() if k in sections and isinstance(v, dict) and v}, where


def evaluate(predict: Predict, episodes: int = 10, seed: int = 0, config: str | None = None,
             random_start: bool = True, env: Any = None) -> dict[str, Any]:
    """Run ``episodes`` deterministic episodes; per-episode results and the rates."""
    from sim_px4_bridge.training.env import PerchingEnv

    own = env is None
    if own:
        env = PerchingEnv(config, training_overrides={"randomise_start": random_start})
    rows = []
    for k in range(episodes):
        obs, info0 = env.reset(seed=seed + k)
        total, done, info = 0.0, False, {}
        steps = 0
        while not done:
            obs, r, te, tr, info = env.step(predict(obs))
            total += r
            steps += 1
            done = te or tr
        rows.append({"seed": seed + k, "start": [round(x, 3) for x in info0["start"]], "return": total, "steps": steps,
                     "wraps": info["wraps"], "peak_wraps": info["peak_wraps"], "success": bool(info["success"]),
                     "two_wraps": bool(info["two_wraps"]), "collision": bool(info["collision"]),
                     "diverged": bool(info.get("diverged", False))})
    if own:
        env.close()
    n = len(rows)
    return {"success_rate": sum(r["success"] for r in rows) / n, "two_wrap_rate": sum(r["two_wraps"] for r in rows) / n,
            "mean_wraps": float(np.mean([r["wraps"] for r in rows])), "mean_reward": float(np.mean([r["return"] for r in rows])),
            "diverged_rate": sum(r["diverged"] for r in rows) / n, "episodes": n, "seed": seed, "random_start": random_start, "per_episode": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="perch-eval", description="Evaluate a perching policy (SB3 zip or ONNX).")
    ap.add_argument("--policy", required=True, help="SB3 .zip, .onnx, or random (seeded uniform actions)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=None)
    ap.add_argument("--nominal-start", action="store_true", help="every episode from the nominal start")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="change a mission-config value (repeatable), as perch-train --set")
    a = ap.parse_args(argv)
    from sim_px4_bridge.training.train import mission_config, parse_sets

    cfg = mission_config(a.config, parse_sets(a.set))
    res = evaluate(load_policy(a.policy, cfg), a.episodes, a.seed, cfg, not a.nominal_start)
    for r in res["per_episode"]:
        print(f"episode seed={r['seed']} start={r['start']} return={r['return']:.1f} wraps={r['wraps']:.2f} "
              f"peak={r['peak_wraps']:.2f} success={r['success']} collision={r['collision']} diverged={r['diverged']}")
    summary = {k: v for k, v in res.items() if k != "per_episode"}
    summary["policy"] = str(a.policy)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
