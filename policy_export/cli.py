"""``policy-export``: SB3 SAC/SACfD model -> self-describing ONNX policy; ``inspect`` prints one.

Usage::

    policy-export MODEL.zip -o policy.onnx [--config FILE] [--run-info FILE] [--train-command CMD]
                  [--seed N] [--agent NAME] [--parity-samples N] [--rollout-episodes N] [--env perching|standin]
    policy-export inspect policy.onnx [--json] [--config FILE]

Exit codes: 0 done, 2 bad input or a failed check (the message names the file and the problem;
no stack trace), 1 an unexpected internal error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from flightstack.core.cli_errors import run_cli
from flightstack.core.config import load_config
from flightstack.core.errors import ConfigError, PolicyError
from flightstack.planning.policy import load_policy

__all__ = ["main"]


def _export_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="policy-export",
        description="Export the deterministic actor of an SB3 SAC/SACfD model to an ONNX policy with its "
                    "contract in the metadata, after checking ONNX against torch. "
                    "`policy-export inspect FILE.onnx` prints a policy's metadata.",
    )
    p.add_argument("model", type=Path, help="SB3 model .zip (SAC or SACfD)")
    p.add_argument("-o", "--output", type=Path, required=True, help="ONNX file to write")
    p.add_argument("--config", type=Path, help="mission TOML the model was trained with (default: the run record)")
    p.add_argument("--run-info", type=Path, help="run record JSON (default: found beside the model)")
    p.add_argument("--train-command", help="the training command, if no run record holds it")
    p.add_argument("--seed", type=int, help="the training seed, if no run record holds it")
    p.add_argument("--agent", help="agent name for the metadata, e.g. 'SACfD [A, A-]'")
    p.add_argument("--parity-samples", type=int, default=10_000, help="random observations for the parity check")
    p.add_argument("--rollout-episodes", type=int, default=3, help="episodes flown with SB3 and ONNX")
    p.add_argument("--episode-seed", type=int, default=0, help="seed of the first parity episode")
    p.add_argument("--opset", type=int, help="ONNX opset (default: the exporter's current one)")
    p.add_argument("--env", choices=("perching", "standin"), default="perching",
                   help="env to fly the parity episodes in (standin: the tiny test env)")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def _inspect_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="policy-export inspect", description="Print an ONNX policy's metadata contract "
                                "(after the flight stack's own load checks).")
    p.add_argument("policy", type=Path)
    p.add_argument("--json", action="store_true", help="print the contract as JSON")
    p.add_argument("--config", type=Path, help="also check it against this mission TOML")
    return p


def _fail(msg: str) -> int:
    print(f"policy-export: error: {msg}", file=sys.stderr)
    return 2


def _inspect(argv: Sequence[str]) -> int:
    args = _inspect_parser().parse_args(argv)
    try:
        policy = load_policy(args.policy)
        if args.json:
            print(json.dumps(policy.contract.to_dict(), indent=2, sort_keys=True))
        else:
            print(policy.describe())
        if args.config is not None:
            cfg = load_config(args.config)
            policy.check_mission(cfg)
            print(f"mission {args.config}: the policy fits")
    except (PolicyError, ConfigError) as exc:
        return _fail(str(exc))
    return 0


def _export(argv: Sequence[str]) -> int:
    args = _export_parser().parse_args(argv)
    try:
        cfg = load_config(args.config) if args.config is not None else None
        import torch

        torch.set_num_threads(1)  # a small MLP gains nothing from threads; the machine is shared
        from policy_export.export import export_policy  # optional [train] dependencies: torch, the training env

        factory = None
        if args.env == "standin":
            from policy_export.standin import StandInPerchingEnv  # optional [train] dependency: gymnasium

            factory = StandInPerchingEnv
        res = export_policy(
            args.model, args.output, config=cfg, run_json=args.run_info, command=args.train_command,
            seed=args.seed, agent=args.agent, env_factory=factory, n_random=args.parity_samples,
            rollout_episodes=args.rollout_episodes, episode_seed=args.episode_seed, opset=args.opset,
            log=None if args.quiet else (lambda m: print(m, flush=True)),
        )
    except (PolicyError, ConfigError) as exc:
        return _fail(str(exc))
    if args.quiet:
        print(res.output)
    return 0


def _main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "inspect":
        return _inspect(argv[1:])
    if argv and argv[0] == "export":
        argv = argv[1:]
    return _export(argv)



def main(argv: Sequence[str] | None = None) -> int:
    """The console script ``policy-export``: bad input is one line naming it, exit 2 (``flightstack.core.cli_errors``)."""
    return run_cli("policy-export", _main, argv)

if __name__ == "__main__":
    sys.exit(main())
