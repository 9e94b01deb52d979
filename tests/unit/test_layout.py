"""The layout's rules, checked on the source (docs/architecture.md states them):

- no import circles between the project's modules;
- ``flightstack`` (what ships onboard) imports neither the simulator, the harness, nor torch,
  pybullet or stable-baselines3, at any level;
- ``flightstack.core`` imports nothing of the onboard application: every package may share it;
- project imports sit at module level, except where an optional dependency forces a local one
  (the line then says so in a comment, with the word "optional");
- nothing the code, tests or docs read points outside the repository.

Static (``ast``), so a violation is named with its file and line without importing anything.
"""

from __future__ import annotations

import ast
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("flightstack", "sim_px4_bridge", "policy_export")
HEAVY = ("torch", "pybullet", "stable_baselines3")


@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # the imported module (project modules resolved to the deepest module that exists)
    line: int
    local: bool  # inside a function
    text: str


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _sources() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((REPO / pkg).rglob("*.py")):
            out[_module_name(p)] = p
    return out


SOURCES = _sources()


def _resolve(name: str) -> str:
    """The deepest project module a dotted name refers to (``a.b.C`` -> ``a.b``)."""
    while name and name not in SOURCES:
        name = name.rpartition(".")[0]
    return name


def _imports(module: str, path: Path) -> list[Import]:
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src, str(path))
    found: list[Import] = []

    def visit(node: ast.AST, local: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for a in child.names:
                    found.append(Import(module, a.name, child.lineno, local, lines[child.lineno - 1]))
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                for a in child.names:
                    full = f"{child.module}.{a.name}"
                    target = full if _resolve(full) == full else child.module
                    found.append(Import(module, target, child.lineno, local, lines[child.lineno - 1]))
            visit(child, inner)

    visit(tree, False)
    return found


IMPORTS = [imp for m, p in SOURCES.items() for imp in _imports(m, p)]


def _is_project(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _where(imp: Import) -> str:
    return f"{SOURCES[imp.module].relative_to(REPO)}:{imp.line}: {imp.text.strip()}"


def test_no_import_circles() -> None:
    graph: dict[str, set[str]] = {m: set() for m in SOURCES}
    for imp in IMPORTS:
        if _is_project(imp.target) and not imp.local:
            target = _resolve(imp.target)
            if target and target != imp.module:
                graph[imp.module].add(target)
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                dfs(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            dfs(m)
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_flightstack_never_imports_the_simulator_or_heavy_libraries() -> None:
    bad = [_where(i) for i in IMPORTS if i.module.startswith("flightstack")
           and (i.target.split(".")[0] in HEAVY or i.target.startswith(("sim_px4_bridge", "policy_export")))]
    assert not bad, "flightstack must not import these:\n" + "\n".join(bad)


def test_core_imports_nothing_of_the_onboard_application() -> None:
    bad = [_where(i) for i in IMPORTS if i.module.startswith("flightstack.core")
           and _is_project(i.target) and not i.target.startswith("flightstack.core")]
    assert not bad, "flightstack.core is shared by every package and imports only itself:\n" + "\n".join(bad)


def test_project_imports_are_at_module_level() -> None:
    bad = [_where(i) for i in IMPORTS if i.local and _is_project(i.target)
           and "optional" not in i.text and "deferred" not in i.text]
    assert not bad, ("function-level project imports (hoist them, or say in a comment which optional "
                     "dependency forces them, or why the import is deferred):\n" + "\n".join(bad))


def _tracked_text_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    keep = (".py", ".md", ".toml", ".sh", ".txt")
    this = Path(__file__).resolve()  # it spells the patterns it looks for
    return [REPO / f for f in out if (f.endswith(keep) or f in ("run", ".ci/run")) and (REPO / f).exists()
            and (REPO / f).resolve() != this]


#: a sibling folder of the checkout, and the development machine's root (spelled in pieces, so this
#: file does not name them itself)
OUTSIDE = [r"\.\." + "/" + r"shared\b", "/" + "work" + "/"]


@pytest.mark.parametrize("pattern", OUTSIDE)
def test_nothing_points_outside_the_repository(pattern: str) -> None:
    rx = re.compile(pattern)
    bad = [f"{p.relative_to(REPO)}:{n}" for p in _tracked_text_files()
           for n, ln in enumerate(p.read_text(errors="replace").splitlines(), 1) if rx.search(ln)]
    assert not bad, f"{pattern!r} (a path outside the repository) in:\n" + "\n".join(bad)


#: how a work period or team process shows up in text (numbered sessions or issues, team notes,
#: the dates the work was done; the recordings' own flight dates, 2024, are data and stay)
HISTORY = re.compile(r"\b[Ss]essions? \d+|\b[Ss]ession-\d+|\b(first|second|third|last|earlier|later) session\b"
                     r"|\b[Ii]ssues? #?\d+|TEAM_NOTES|work period|parallel workers|\b202[5-9]-\d\d-\d\d\b")


def test_no_work_periods_or_team_process_in_docs_and_code() -> None:
    bad = [f"{p.relative_to(REPO)}:{n}: {ln.strip()[:100]}" for p in _tracked_text_files()
           for n, ln in enumerate(p.read_text(errors="replace").splitlines(), 1) if HISTORY.search(ln)]
    assert not bad, "history belongs in commit messages, not in the tree:\n" + "\n".join(bad)


def test_the_architecture_page_matches_the_tree() -> None:
    """Every package folder is described in docs/architecture.md, and every repository path it
    names exists."""
    page = (REPO / "docs" / "architecture.md").read_text()
    folders = sorted({str(p.parent.relative_to(REPO)) for m, p in SOURCES.items() if p.name == "__init__.py"})
    missing = [f for f in folders if f + "/" not in page and f"`{f}`" not in page]
    assert not missing, "package folders not described in docs/architecture.md: " + ", ".join(missing)
    named = set(re.findall(r"`((?:flightstack|sim_px4_bridge|policy_export|tests|benchmarks|experiments|"
                           r"mission_configs|models|policies|results|docs)/[\w./-]*)`", page))
    gone = sorted(n for n in named if "*" not in n and not (REPO / n.rstrip("/")).exists())
    assert not gone, "docs/architecture.md names paths that do not exist: " + ", ".join(gone)


def test_the_main_job_flies_the_policy_the_benchmarks_and_tests_name() -> None:
    """``./run mission``'s default and ``sim_px4_bridge.sitl.batch.BUNDLED_POLICY`` (what the
    benchmarks and the mission tests fly) are one policy, and it is in the tree."""
    from sim_px4_bridge.sitl.batch import BUNDLED_POLICY

    run = (REPO / "run").read_text()
    assert re.search(rf"--policy {re.escape(BUNDLED_POLICY)}(\s|$)", run), "run's default policy is another file"
    assert (REPO / BUNDLED_POLICY).is_file()
