"""The package's floors (DESIGN.md): a module imports only from its own floor or below, and no import cycle.

Imports are read from the source (AST), deferred imports inside functions included: a deferred import up a
floor is still an upward dependency. When a lower floor needs something from a higher one, the definition is on
the wrong floor: move it down.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "swingrl"

# The floors, lowest first: the one place the layer order is written.
FLOORS = (
    ("swingrl.spaces", "swingrl.levels", "swingrl.episodes", "swingrl.artifacts", "swingrl.state_dicts",
     "swingrl.runfiles", "swingrl.versions", "swingrl.options"),
    ("swingrl.sim",),
    ("swingrl.agents",),
    ("swingrl.rollout", "swingrl.wm_data"),
    ("swingrl.eval",),
    ("swingrl.rl",),
    ("swingrl.rig",),
    ("swingrl.cli", "swingrl"),  # entry points; the package root registers the Gymnasium envs
)


def floor_of(module: str) -> int:
    best = None
    for level, prefixes in enumerate(FLOORS):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > len(best[1]):
                    best = (level, prefix)
    if best is None:
        raise AssertionError(f"{module} is on no floor: add it to FLOORS in {Path(__file__).name}")
    return best[0]


def module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = list(path.relative_to(package.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_imports(package: Path = PACKAGE) -> dict[str, set[tuple[str, int]]]:
    """module → {(imported swingrl module, line)}; ``from swingrl.x import y`` names module swingrl.x.y if it is one."""
    modules = {module_name(p, package): p for p in package.rglob("*.py")}
    imports: dict[str, set[tuple[str, int]]] = {m: set() for m in modules}
    for module, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                           for a in node.names]
            else:
                continue
            imports[module] |= {(t, node.lineno) for t in targets if t.split(".")[0] == "swingrl" and t != module}
    return imports


def test_every_module_is_on_a_floor_and_imports_only_downwards():
    upward = [f"{module} (floor {floor_of(module)}) imports {target} (floor {floor_of(target)}) at line {line}"
              for module, targets in package_imports().items() for target, line in sorted(targets)
              if target != "swingrl" and floor_of(target) > floor_of(module)]
    assert not upward, "imports from a higher floor:\n" + "\n".join(upward)


def import_cycles(imports: dict[str, set[tuple[str, int]]]) -> list[str]:
    graph = {m: sorted({t for t, _ in targets if t in imports}) for m, targets in imports.items()}
    cycles, state, path = [], {}, []  # state: 1 on the current path, 2 done

    def visit(node: str) -> None:
        state[node] = 1
        path.append(node)
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(path[path.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt)
        path.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return cycles


def test_no_import_cycle():
    cycles = import_cycles(package_imports())
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_checker_sees_an_upward_import(tmp_path):
    """The rule is live: a planted sim → agents import is reported."""
    fake = tmp_path / "swingrl"
    (fake / "sim").mkdir(parents=True)
    (fake / "agents").mkdir()
    for f in ("__init__.py", "sim/__init__.py", "agents/__init__.py", "agents/prior.py"):
        (fake / f).write_text("")
    (fake / "sim" / "env.py").write_text("def f():\n    from swingrl.agents.prior import X\n")
    imports = package_imports(fake)
    assert ("swingrl.agents.prior", 2) in imports["swingrl.sim.env"]
    assert floor_of("swingrl.agents.prior") > floor_of("swingrl.sim.env")


def test_the_checker_sees_a_cycle(tmp_path):
    fake = tmp_path / "swingrl"
    (fake / "sim").mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    (fake / "sim" / "__init__.py").write_text("")
    (fake / "sim" / "model.py").write_text("from swingrl.sim import iiwa14\n")
    (fake / "sim" / "iiwa14.py").write_text("def f():\n    from swingrl.sim.model import G\n")
    assert import_cycles(package_imports(fake)) == ["swingrl.sim.iiwa14 -> swingrl.sim.model -> swingrl.sim.iiwa14"]


# Where each optional extra's modules may be imported (pyproject.toml): the base install is everything else.
TRAIN_ONLY = {"torch": ("swingrl.rl", "swingrl.rig.onnx_export", "swingrl.artifacts"),  # artifacts: save, torch loads
              "tensorboard": ("swingrl.rl",), "onnx": ("swingrl.rig.onnx_export",)}


def _external_imports(path: Path) -> set[tuple[str, int]]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {(a.name.split(".")[0], node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add((node.module.split(".")[0], node.lineno))
    return found


def test_torch_and_the_other_training_modules_stay_where_training_and_export_need_them():
    """The base and the rig install run without torch (tests/test_install_rig.py runs the rig one)."""
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = module_name(path)
        for name, line in sorted(_external_imports(path)):
            allowed = TRAIN_ONLY.get(name)
            if allowed and not any(module == a or module.startswith(a + ".") for a in allowed):
                wrong.append(f"{module}:{line} imports {name}")
    assert not wrong, "a training-only module imported outside training and export:\n" + "\n".join(wrong)
