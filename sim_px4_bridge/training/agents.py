"""The agents: one table of what each agent key means, its label and its demonstration sets.

Why one table: perch-train picks an agent's demonstrations by its key, policy-export names the
trained agent in the ONNX metadata by the paper's label, and perch-eval and perch-sweep fly the
two reference agents that are not a model file. Listed once here, a new agent or a renamed label
cannot reach one tool and miss another.

Trained agents (the paper's): ``sac`` (no demonstrations), ``sacfd_A`` (the two optimal flights),
``sacfd_AA-`` (optimal + the three sub-optimal), ``sacfd_AA-F`` (all six); the flights' labels
(A, A-, F) are ``demos.label_flights``'. Reference agents: ``baseline`` (the analytical open-loop
plan of Hauf et al., ``baseline.py``) and ``random`` (uniform actions over the action box).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Agent", "TRAINED", "AGENTS", "BASELINE", "RANDOM", "REFERENCE", "REFERENCE_AGENTS", "DEFAULT_AGENT",
           "label_of"]


@dataclass(frozen=True)
class Agent:
    """One agent: its key on the command line, its label, and what it learns from or flies."""

    key: str
    label: str  # the paper's name (metadata, reports)
    demo_sets: tuple[str, ...] = ()  # a trained agent's demonstration sets (none: plain SAC)
    #: a reference agent's behaviour tag: a sweep cell's key carries it, so a resumed sweep re-runs
    #: the cells of a reference agent whose behaviour changed (bump it when it does)
    revision: str = ""


TRAINED = (
    Agent("sac", "SAC"),
    Agent("sacfd_A", "SACfD [A]", ("A",)),
    Agent("sacfd_AA-", "SACfD [A, A-]", ("A", "A-")),
    Agent("sacfd_AA-F", "SACfD [A, A-, F]", ("A", "A-", "F")),
)
AGENTS = {a.key: a for a in TRAINED}  # perch-train's --agent
DEFAULT_AGENT = "sacfd_AA-"

BASELINE = "baseline"
RANDOM = "random"  # also perch-eval's --policy random
REFERENCE = (
    Agent(BASELINE, "baseline (Hauf et al.)"),
    Agent(RANDOM, "uniform random actions", revision="|uniform2"),
)
REFERENCE_AGENTS = {a.key: a for a in REFERENCE}  # not a model file: perch-eval and perch-sweep fly them


def label_of(key: str | None) -> str | None:
    """The paper's label of a trained agent's key; any other key is its own label (None stays None)."""
    return AGENTS[key].label if key in AGENTS else key
