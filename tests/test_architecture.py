"""The house rules of docs/architecture.md, checked on the source: no import cycle (function-local imports count),
no ``_private`` name imported across subpackages, and importing the lower floors has no side effects."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# The installed layout: spark_gym/ plus the top-level wrappers/ folder installed as spark_gym.wrappers.
ROOTS = {"spark_gym": REPO / "spark_gym", "spark_gym.wrappers": REPO / "wrappers"}


def modules() -> dict[str, Path]:
    found = {}
    for package, root in ROOTS.items():
        for path in root.rglob("*.py"):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            name = ".".join([package, *parts])
            if package == "spark_gym" and name.startswith("spark_gym.wrappers"):
                continue
            found[name] = path
    return found


def imports(name: str, path: Path, known: dict[str, Path]) -> list[tuple[str, str]]:
    """(module imported, name imported or "") for every import statement of the module, nested ones included."""
    is_package = path.name == "__init__.py"
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(alias.name, "") for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name if is_package else name.rsplit(".", 1)[0]
                for _ in range(node.level - 1):
                    base = base.rsplit(".", 1)[0]
                target = base + (f".{node.module}" if node.module else "")
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.append((sub, "") if sub in known else (target, alias.name))
    return found


def graph() -> dict[str, set[str]]:
    known = modules()
    edges = {}
    for name, path in known.items():
        # A module's own parent packages are always imported before it: an edge to them is no cycle.
        targets = {target for target, _ in imports(name, path, known)}
        edges[name] = {t for t in targets if t in known and t != name and not name.startswith(t + ".")}
    return edges


def subpackage(module: str) -> str:
    return ".".join(module.split(".")[:2])


def test_the_import_graph_has_no_cycle():
    edges = graph()
    assert len(edges) > 60  # the whole package was read
    cycles = []
    for start in edges:
        stack, seen = [(start, [start])], set()
        while stack:
            node, path = stack.pop()
            for nxt in edges[node]:
                if nxt == start:
                    cycles.append(" -> ".join([*path, start]))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, [*path, nxt]))
    assert not cycles, "import cycles:\n" + "\n".join(sorted(set(cycles))[:10])


def test_no_private_name_is_imported_across_subpackages():
    known = modules()
    crossings = []
    for name, path in known.items():
        for target, imported in imports(name, path, known):
            if not target.startswith("spark_gym") or subpackage(target) == subpackage(name):
                continue
            private_module = any(part.startswith("_") and not part.startswith("__") for part in target.split("."))
            private_name = imported.startswith("_") and not imported.startswith("__")
            if private_module or private_name:
                crossings.append(f"{name} imports {target}{'.' + imported if imported else ''}")
    assert not crossings, "\n".join(crossings)


def fresh(code: str, **env: str) -> str:
    environ = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")} | env
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environ, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


@pytest.mark.slow
def test_the_trainer_and_encoders_import_neither_gymnasium_nor_an_env():
    out = fresh(
        "import os, sys, spark_gym.trainer, spark_gym.encoders, spark_gym.trainer.config\n"
        "print(sorted(m for m in sys.modules if m == 'gymnasium' or m.startswith(('spark_gym.envs', 'mujoco'))),"
        " os.environ.get('MUJOCO_GL'))"
    )
    assert out == "[] None"


@pytest.mark.parametrize("order", ["spark_gym first", "gymnasium first"])
def test_importing_spark_gym_registers_the_ids_whichever_comes_first(order):
    imports_ = "import spark_gym\nimport gymnasium as gym\n"
    if order == "gymnasium first":
        imports_ = "import gymnasium as gym\nimport spark_gym\n"
    out = fresh(imports_ + "import os\nprint(gym.spec('SparkGym/Metaworld-reach-v0').id, os.environ['MUJOCO_GL'])")
    assert out == "SparkGym/Metaworld-reach-v0 egl"
    assert fresh("import spark_gym, os\nprint(os.environ.get('MUJOCO_GL'))", MUJOCO_GL="osmesa") == "osmesa"


def documented_layers() -> dict[str, set[str]]:
    """The "may import" column of docs/architecture.md's layer table, by layer."""
    allowed = {}
    for line in (REPO / "docs" / "architecture.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("`spark_gym"):
            layer = cells[0].split("`")[1]
            names = [n.strip("` ") for n in cells[2].split(",") if n.strip("` –")]
            allowed[layer] = {n if n.startswith("spark_gym") else f"spark_gym.{n}" for n in names}
    return allowed


def test_layers_import_only_what_docs_architecture_allows():
    allowed = documented_layers()
    assert {"spark_gym.encoders", "spark_gym.trainer", "spark_gym.wrappers", "spark_gym.bc"} <= set(allowed)
    known = modules()
    found: dict[str, set[str]] = {}
    for name, path in known.items():
        for target, _ in imports(name, path, known):
            if target.startswith("spark_gym") and subpackage(target) != subpackage(name):
                found.setdefault(subpackage(name), set()).add(subpackage(target))
    undocumented = sorted(set(found) - set(allowed))
    assert not undocumented, f"layers missing from docs/architecture.md: {undocumented}"
    extra = {layer: sorted(found[layer] - allowed[layer]) for layer in found if found[layer] - allowed[layer]}
    assert not extra, f"imports the layer table of docs/architecture.md does not allow: {extra}"
