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


def test_plugins_import_only_the_contract_layer():
    bad = []
    for tree in PLUGIN_TREES:
        for path in sorted((REPO / tree).rglob("*.py")):
            bad += [f"{path.relative_to(REPO)}: {m}" for m in _harness_imports(path) if not m.startswith("harness.api")]
    assert not bad, "\n".join(bad)


def test_the_contract_layer_imports_nothing_else_of_the_harness():
    code = (
        "import sys, harness.api\n"
        "print(sorted(m for m in sys.modules if m.startswith('harness') and not m.startswith('harness.api')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['harness']"
