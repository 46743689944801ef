"""The package layout's rules, checked on the source: imports point one way
(experiments → data_prep → ibc_jax), no modules import each other (in a cycle of any length,
function-level imports included), scripts define their flags only when run, and no script
imports another script."""

import ast
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOWER = {"ibc_jax": ("data_prep", "experiments", "tests"), "data_prep": ("experiments", "tests"),
         "experiments": ("tests",)}


def sources(package: str):
    for folder, _, names in os.walk(os.path.join(ROOT, package)):
        for name in sorted(names):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                yield os.path.relpath(path, ROOT), ast.parse(open(path, encoding="utf-8").read())


def imported_modules(tree) -> list[tuple[int, str]]:
    """`(line, module)` of every import, at any depth (function-level imports included)."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out += [(node.lineno, node.module)]
            out += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return out


@pytest.mark.parametrize("package", sorted(LOWER))
def test_imports_point_one_way(package):
    bad = [f"{path}:{line} imports {module}" for path, tree in sources(package)
           for line, module in imported_modules(tree)
           if module.split(".")[0] in LOWER[package]]
    assert not bad, "\n".join(bad)


def test_importing_the_library_loads_no_data_prep():
    code = ("import sys, ibc_jax.configs, ibc_jax.training, ibc_jax.rollout, "
            "ibc_jax.tasks.gaze.env, ibc_jax.tasks.gaze.metrics, ibc_jax.tasks.particle.gym, "
            "ibc_jax.tasks.particle.render, ibc_jax.cli; "
            "assert not [m for m in sys.modules if m.split('.')[0] in ('data_prep', "
            "'experiments')], sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT,
                   env={**os.environ, "PYTHONPATH": ROOT})


def is_script(tree) -> bool:
    return any(isinstance(node, ast.If) and "__main__" in ast.unparse(node.test)
               for node in tree.body)


DEFINERS = ("DEFINE_", "define_config_file", "mark_flag_as_required")


def test_scripts_define_flags_only_when_run():
    """Module-level code of a script defines no flag (they are in `define_flags()`, called
    under `if __name__ == "__main__":`), so importing one never clashes with another."""
    bad = []
    for path, tree in sources("experiments"):
        if not is_script(tree):
            continue
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.If)):
                continue
            text = ast.unparse(node)
            if any(d in text for d in DEFINERS):
                bad.append(f"{path}:{node.lineno}: {text[:80]}")
        main = [n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)]
        if "define_flags()" not in ast.unparse(main[0]) and any(
                d in ast.unparse(tree) for d in DEFINERS):
            bad.append(f"{path}: flags defined but no define_flags() under __main__")
    assert not bad, "\n".join(bad)


def test_no_script_imports_another_script():
    scripts = {path[:-3].replace(os.sep, ".") for path, tree in sources("experiments")
               if is_script(tree)}
    scripts |= {path[:-3].replace(os.sep, ".") for path, tree in sources("data_prep")
                if is_script(tree)}
    bad = [f"{path}:{line} imports the script {module}"
           for package in ("ibc_jax", "data_prep", "experiments")
           for path, tree in sources(package)
           for line, module in imported_modules(tree) if module in scripts]
    assert len(scripts) >= 14 and not bad, "\n".join(bad)


def _definitions(name: str) -> list[str]:
    return [f"{path}:{node.lineno}" for package in ("ibc_jax", "data_prep", "experiments")
            for path, tree in sources(package) for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef) and node.name == name]


def test_one_looked_at_rule_and_one_shift_segmentation_in_the_tree():
    """Who looks at whom and where a gaze shift starts are defined once (the simulator's
    validation and the policies' scores use the same two functions)."""
    assert _definitions("looked_at") == ["ibc_jax/tasks/gaze/metrics.py:" + _definitions(
        "looked_at")[0].split(":")[1]]
    assert [d.split(":")[0] for d in _definitions("shift_runs")] == [
        "ibc_jax/tasks/gaze/metrics.py"]


def test_the_gaze_experiments_compute_no_metric():
    """`experiments/gaze/` holds scripts and reporting: every figure it prints comes from the
    task's evaluator (`ibc_jax.tasks.gaze.evaluation`), none from its own arithmetic on
    trajectories."""
    bad = [f"{path}:{line} imports {module}" for path, tree in sources("experiments")
           if path.startswith(os.path.join("experiments", "gaze"))
           for line, module in imported_modules(tree)
           if module.startswith(("ibc_jax.tasks.gaze.metrics", "ibc_jax.tasks.gaze.baselines"))]
    assert not bad, "\n".join(bad)


def _module_of(path: str) -> str:
    name = path[:-3].replace(os.sep, ".")
    return name[: -len(".__init__")] if name.endswith(".__init__") else name


def import_graph() -> dict[str, set[str]]:
    """module -> the project's modules it imports, at any depth (function-level imports too);
    `from a.b import c` is an edge to `a.b.c` when that is a module, else to `a.b`."""
    trees = {_module_of(path): tree for package in LOWER for path, tree in sources(package)}

    def resolve(name: str) -> str:
        while name and name not in trees:
            name = name.rpartition(".")[0]
        return name

    graph = {}
    for module, tree in trees.items():
        names = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names += [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names += [f"{node.module}.{alias.name}" for alias in node.names]
        graph[module] = {t for t in map(resolve, names) if t and t != module}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_cycle_of_three_and_nothing_in_a_chain():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_no_two_modules_import_each_other():
    graph = import_graph()
    assert "data_prep.gaze.examples" in graph["data_prep.gaze.beam"]
    assert not cycles(graph), cycles(graph)
