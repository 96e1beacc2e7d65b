"""The import arrows: plug-ins (adapters, methods, suites, the example package) use only the
harness's contract layer (harness.api), and that layer imports nothing else of the harness."""

import ast
import subprocess
import sys

from conftest import REPO

PLUGIN_TREES = ("adapters", "methods", "suites", "examples")


def _harness_imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "harness":
            yield node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.split(".")[0] == "harness")


def _plugin_imports(path):
    for node in ast.walk(ast.parse(path.read_text())):
        names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
        names += [a.name for a in node.names] if isinstance(node, ast.Import) else []
        yield from (n for n in names if n.split(".")[0] in PLUGIN_TREES)


def test_plugins_import_only_the_contract_layer():
    bad = []
    for tree in PLUGIN_TREES:
        for path in sorted((REPO / tree).rglob("*.py")):
            bad += [f"{path.relative_to(REPO)}: {m}" for m in _harness_imports(path) if not m.startswith("harness.api")]
    assert not bad, "\n".join(bad)


def test_the_engine_imports_no_plugin_package():
    """harness/ reaches the built-in backbones, methods and suites through the registry only."""
    bad = [f"{p.relative_to(REPO)}: {n}" for p in sorted((REPO / "harness").rglob("*.py")) for n in _plugin_imports(p)]
    assert not bad, "\n".join(bad)


def test_the_benchmarks_build_through_the_harness_not_by_hand():
    """A benchmark times what a cell runs: it builds backbones, methods and suites through the
    registry and ``harness.experiments.build``, never by importing a plug-in class."""
    bad = [
        f"{p.relative_to(REPO)}: {n}" for p in sorted((REPO / "benchmarks").rglob("*.py")) for n in _plugin_imports(p)
    ]
    assert not bad, "\n".join(bad)


def test_the_example_plugin_needs_only_harness_api():
    for path in sorted((REPO / "examples").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert node.module.split(".")[0] not in PLUGIN_TREES, f"{path}: {node.module}"
                if node.module.split(".")[0] == "harness":
                    assert node.module == "harness.api", f"{path}: {node.module} (harness.api alone is the contract)"


def test_the_contract_layer_imports_nothing_else_of_the_harness():
    code = (
        "import sys, harness.api\n"
        "print(sorted(m for m in sys.modules if m.startswith('harness') and not m.startswith('harness.api')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['harness']"


STAGES = ("tracking", "evaluation", "data", "training", "experiments", "serving", "results", "cli")  # lowest first
SHARED = ("api", "config", "device", "faults", "kernels", "progress")  # importable from every stage


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_each_stage_imports_only_the_stages_before_it():
    bad = []
    for path in sorted((REPO / "harness").rglob("*.py")):
        rel = path.relative_to(REPO / "harness")
        own = rel.parts[0].removesuffix(".py")
        if own in ("api", "__init__"):
            continue
        for m in _harness_imports(path):
            other = _part(m)
            if other in SHARED or other == own or other == "":
                continue
            allowed = own in STAGES and other in STAGES and STAGES.index(other) < STAGES.index(own)
            if not allowed:
                bad.append(f"harness/{rel}: imports {m}")
    assert not bad, "\n".join(bad)
