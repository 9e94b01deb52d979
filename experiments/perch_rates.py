"""How often does each agent perch by the physical definition, each sub-criterion apart?

The rates ``perch-eval`` prints (``on_bar_rate``, ``clearance_rate``, ``no_fouling_rate``,
``descends_rate``, ``success_rate``; ``sim_px4_bridge.perch``) for uniform random actions, SAC's
untrained actors (perch-train's networks before any update, ``build_model``) and every committed
model in ``models/`` (each in the config its card records, its ``sets``), over the same episodes:
``--episodes`` random arc starts from ``--seed`` (perch-eval's), deterministic actions, the
descent flown from every end state whose cord is on the bar. One line per agent, then
``agents=<n> best_success=<agent>:<rate> random_success=<rate>``.

    python experiments/perch_rates.py [--episodes 20] [--seed 1000] [--untrained-seeds 0 1]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


from flightstack.core.overrides import mission_config
from sim_px4_bridge.training.evaluate import evaluate
from sim_px4_bridge.training.policies import load_policy
from sim_px4_bridge.training.provenance import trained_task
from sim_px4_bridge.training.train import untrained_sac

MODELS = Path(__file__).resolve().parents[1] / "models"
KEYS = ("on_bar_rate", "clearance_rate", "no_fouling_rate", "descends_rate", "success_rate")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--untrained-seeds", type=int, nargs="*", default=[0, 1])
    ap.add_argument("--models", nargs="*", default=None, help="model zips (default: models/*.zip)")
    a = ap.parse_args()
    base = mission_config(None)
    agents = [("random", base, lambda cfg: load_policy("random", cfg))]
    agents += [(f"untrained_s{s}", base, lambda cfg, s=s: untrained_sac(cfg, s)) for s in a.untrained_seeds]
    for z in (a.models if a.models is not None else sorted(str(p) for p in MODELS.glob("*.zip"))):
        card = Path(z).with_suffix(".json")
        rec = json.loads(card.read_text()) if card.exists() else {}
        # the world the model was trained in: its card's mission file (the vehicle's PX4 tune is in it) and sets
        cfg = mission_config(rec.get("config_path"), rec.get("sets") or {})
        task = trained_task(z)  # a box model is flown with box actions, each with its own observation
        if task:
            cfg = cfg.replace(training=task)
        agents.append((Path(z).stem, cfg, lambda cfg, z=z: load_policy(z, cfg)))
    results = []
    for name, cfg, make in agents:
        res = evaluate(make(cfg), a.episodes, a.seed, cfg, True)
        results.append((name, res))
        rates = " ".join(f"{k}={res[k]:.2f}" for k in KEYS)
        print(f"agent={name} episodes={res['episodes']} {rates} mean_wraps={res['mean_wraps']:.2f}", flush=True)
    best = max(results, key=lambda r: r[1]["success_rate"])
    print(f"agents={len(results)} best_success={best[0]}:{best[1]['success_rate']:.2f} "
          f"random_success={results[0][1]['success_rate']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
