"""The layout of the project's own Python modules: no import circle among them, each module at most
600 lines, every package folder installed, every user-facing command answering ``--help``.

The modules are read, not imported: every ``import`` statement (also those inside functions,
which run later but still tie the modules together) is parsed with ``ast``.
"""
from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# source folder -> the package name its top level installs as ("": its files and packages are
# top-level modules); the mapping of pyproject.toml's package-dir
SOURCE_ROOTS = {ROOT / "fmu_src": "", ROOT / "scenarios": "rigidfmu_scenarios"}
MAX_LINES = 600


def project_modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module a source root installs (its top-level
    files, and the packages below it: folders with an __init__.py, all the way down)."""
    modules: dict[str, Path] = {}

    def walk(folder: Path, prefix: list[str]):
        for f in sorted(folder.glob("*.py")):
            modules[".".join(prefix + ([] if f.stem == "__init__" else [f.stem]))] = f
        for sub in sorted(d for d in folder.iterdir() if (d / "__init__.py").is_file()):
            walk(sub, prefix + [sub.name])

    for root, package in SOURCE_ROOTS.items():
        if root.is_dir():
            walk(root, [package] if package else [])
    return modules


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project's modules that ``name`` imports anywhere in its file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def known(dotted: str) -> str | None:   # the longest prefix that is a project module
        parts = dotted.split(".")
        while parts:
            if ".".join(parts) in modules:
                return ".".join(parts)
            parts.pop()
        return None

    found: set[str | None] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(known(a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            for a in node.names:
                found.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else known(base))
    return {m for m in found if m is not None and m != name}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as a closed
    path through its modules (a -> b -> ... -> a)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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
                found.append(path_through(sorted(component), graph))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def path_through(component: list[str], graph: dict[str, set[str]]) -> list[str]:
    """A shortest circle from the component's first module back to itself (breadth first)."""
    members, start = set(component), component[0]
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if w not in previous:
                    previous[w] = v
                    nxt.append(w)
        frontier = nxt
    return component


def test_the_import_graph_has_no_circle():
    modules = project_modules()
    assert {"rigidfmu", "rigidfmu_crosscheck", "rigidfmu_scenarios.harness", "rigidfmu_build.build",
            "rigidfmu_scenarios.studies.sweep"} <= set(modules)
    graph = {name: imports_of(name, path, modules) for name, path in modules.items()}
    assert "rigidfmu_scenarios.studies.sweep_worker" in graph["rigidfmu_scenarios.studies.sweep_run"]
    found = circles(graph)
    assert not found, "import circles: " + "; ".join(" -> ".join(c) for c in found)


def test_the_circle_finder_finds_a_circle_and_names_it():
    """The finder itself on a known graph: a -> b -> c -> a beside an acyclic tail c -> d."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}
    assert circles(graph) == [["a", "b", "c", "a"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_a_function_level_import_is_an_edge(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from rigidfmu_scenarios.studies import sweep\n    return sweep\n")
    modules = {"m": f, "rigidfmu_scenarios.studies.sweep": f, "rigidfmu_scenarios.studies": f}
    assert imports_of("m", f, modules) == {"rigidfmu_scenarios.studies.sweep"}


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_every_module_is_at_most_600_lines():
    over = {str(p.relative_to(ROOT)): _lines(p) for p in project_modules().values()
            if _lines(p) > MAX_LINES}
    assert not over, f"modules over {MAX_LINES} lines (split them by job): {over}"


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_package_folder_is_installed():
    """pyproject.toml lists the packages (a find cannot name the folder scenarios/
    rigidfmu_scenarios): a new package folder that is not listed would be missing from a
    regular install."""
    packages = {name for name, path in project_modules().items() if path.name == "__init__.py"}
    assert set(_pyproject()["tool"]["setuptools"]["packages"]) == packages


def test_the_user_facing_commands_answer_help():
    """Every console script of the scenarios' jobs, and the same module with ``python -m``:
    exit status 0 and a usage line naming its options."""
    scripts = {name: target.split(":")[0] for name, target in _pyproject()["project"]["scripts"].items()
               if target.startswith("rigidfmu_scenarios.")}
    assert {"rigidfmu-scenarios", "rigidfmu-sweep", "rigidfmu-cosim", "rigidfmu-ssp", "rigidfmu-libcosim",
            "rigidfmu-bench", "rigidfmu-fuzz"} <= set(scripts)
    bindir = Path(sys.executable).parent
    commands = {}
    for name, module in scripts.items():
        script = bindir / name
        assert script.is_file(), f"{script}: not installed (pip install -e . again)"
        commands[name] = [str(script), "--help"]
        commands[f"-m {module}"] = [sys.executable, "-m", module, "--help"]
    procs = {k: subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT.parent)
             for k, c in commands.items()}
    for k, p in procs.items():
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0 and "usage:" in out and "-h, --help" in out, (k, p.returncode, err[-2000:])
