"""The agent table (agents.py) is what perch-train, perch-sweep and policy-export read."""

from sim_px4_bridge.training import agents
from sim_px4_bridge.training.agents import AGENTS, REFERENCE_AGENTS, label_of


def test_the_papers_agents_their_labels_and_demonstrations():
    assert {k: (a.label, a.demo_sets) for k, a in AGENTS.items()} == {
        "sac": ("SAC", ()), "sacfd_A": ("SACfD [A]", ("A",)), "sacfd_AA-": ("SACfD [A, A-]", ("A", "A-")),
        "sacfd_AA-F": ("SACfD [A, A-, F]", ("A", "A-", "F"))}
    assert agents.DEFAULT_AGENT in AGENTS
    assert label_of("sacfd_AA-") == "SACfD [A, A-]" and label_of("my_agent") == "my_agent" and label_of(None) is None


def test_reference_agents_are_not_model_files_and_carry_their_revision():
    assert set(REFERENCE_AGENTS) == {"baseline", "random"} and not set(REFERENCE_AGENTS) & set(AGENTS)
    # the sweep's cell keys carry these: changing one re-runs that agent's cells on resume
    assert {k: a.revision for k, a in REFERENCE_AGENTS.items()} == {"baseline": "", "random": "|uniform2"}
