"""The dependency rules of docs/architecture.md, checked on the source with ``ast``.

Every ``.py`` file under the project's packages is parsed (nothing is imported);
every ``import`` statement counts, including the lazy ones inside functions. An
import names the module it makes Python load: ``from pkg import name`` is an edge
to ``pkg.name`` when that is a module of the project, else to ``pkg``.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rig", "ident", "drivers", "sim_backend", "reproduce", "cliutil")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found[_module_name(path)] = path
    return found


SOURCES = _sources()


def _imports(module: str, path: Path) -> set[str]:
    """The project modules ``module`` imports, anywhere in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                if not is_package:
                    base = base[:-1]
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            for alias in node.names:
                full = f"{prefix}.{alias.name}"
                names.add(full if full in SOURCES else prefix)
    out = set()
    for name in names:
        # `import a.b.c` loads a.b.c; keep the longest project module the name denotes
        while name and name not in SOURCES:
            name = name.rpartition(".")[0]
        if name and name != module:
            out.add(name)
    return out


GRAPH = {module: _imports(module, path) for module, path in SOURCES.items()}


def _top(module: str) -> str:
    return module.split(".")[0]


def _violations(rule) -> list[str]:
    return sorted(f"{m} imports {d}" for m, deps in GRAPH.items() for d in deps if rule(m, d))


def test_the_walk_sees_lazy_imports_and_every_package():
    assert {_top(m) for m in SOURCES} == set(PACKAGES)
    # rig.cli reaches reproduce and ident only inside functions: the walk must see them
    assert "reproduce" in GRAPH["rig.cli"] or "reproduce.campaign" in GRAPH["rig.cli"]
    assert "ident.errors" in GRAPH["rig.cli"]
    assert "rig.recording" in GRAPH["rig.runner"]


def test_no_import_cycles():
    cycles = []
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(GRAPH[m]):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_rig_imports_neither_ident_nor_reproduce_outside_its_command_line():
    allowed = {"rig.cli", "rig.__main__"}
    assert not _violations(lambda m, d: _top(m) == "rig" and m not in allowed
                           and _top(d) in ("ident", "reproduce"))


def test_only_the_rig_command_line_imports_reproduce():
    assert not _violations(lambda m, d: _top(d) == "reproduce" and _top(m) != "reproduce"
                           and m != "rig.cli")


def test_ident_reaches_rig_only_through_the_recording_loader():
    # depends on arch-ident's branch (ident/) where ident still imports other rig modules
    assert not _violations(lambda m, d: _top(m) == "ident" and _top(d) == "rig"
                           and not (d == "rig.recording" or d.startswith("rig.recording.")))
    assert not _violations(lambda m, d: _top(m) == "ident"
                           and _top(d) in ("drivers", "sim_backend", "reproduce"))


def test_no_driver_imports_the_simulator():
    # depends on arch-can's branch (drivers/can/): today drivers/can_backend.py starts
    # sim_backend.can_nodes lazily
    assert not _violations(lambda m, d: _top(m) == "drivers" and _top(d) == "sim_backend")


def test_the_simulator_uses_no_driver_backend():
    # sim_backend may use the drivers' pure protocol modules, never a driver backend
    assert not _violations(lambda m, d: _top(m) == "sim_backend" and _top(d) == "drivers"
                           and d.rpartition(".")[2].endswith("backend"))


def test_backends_and_the_bench_side_do_not_reach_up():
    assert not _violations(lambda m, d: _top(m) in ("drivers", "sim_backend")
                           and _top(d) in ("ident", "reproduce"))


def test_cliutil_imports_nothing_of_the_project():
    assert not _violations(lambda m, d: _top(m) == "cliutil" and _top(d) != "cliutil")


@pytest.mark.parametrize("package", PACKAGES)
def test_source_cites_docs_not_spec(package):
    # ident/ and rig/recording/ depend on arch-ident's branch, drivers/ on arch-can's
    cited = []
    for module, path in SOURCES.items():
        if _top(module) != package:
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"\bSPEC\b", line):
                cited.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not cited, "cite docs/*.md instead:\n" + "\n".join(cited)


def test_the_docs_the_architecture_page_names_exist():
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    for name in re.findall(r"\(([a-z0-9-]+\.md)\)", text):
        assert (ROOT / "docs" / name).is_file(), name


def _third_party_imports() -> dict[str, set[str]]:
    """Top-level names of the modules outside the project and the standard library that
    the packages import (anywhere: lazy imports too, but not those a ``try`` guards with
    ``except ImportError``) -> the modules importing them."""
    import sys

    def guarded(tree) -> set[int]:
        # imports inside ``try: ... except ImportError`` are optional by design
        ids = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Try) and any(
                    isinstance(h.type, ast.Name) and h.type.id in ("ImportError",
                                                                   "ModuleNotFoundError")
                    for h in node.handlers):
                ids.update(id(n) for stmt in node.body for n in ast.walk(stmt))
        return ids

    found: dict[str, set[str]] = {}
    for module, path in SOURCES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        optional = guarded(tree)
        for node in ast.walk(tree):
            if id(node) in optional:
                continue
            if isinstance(node, ast.Import):
                tops = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                tops = [node.module.split(".")[0]]
            else:
                continue
            for top in tops:
                if top not in PACKAGES and top not in sys.stdlib_module_names:
                    found.setdefault(top, set()).add(module)
    return found


#: distribution name (pyproject) -> the top-level module it provides
PROVIDES = {"python-can": "can", "foxglove-sdk": "foxglove", "control": "control",
            "zstandard": "zstandard", "mcap": "mcap", "nidaqmx": "nidaqmx", "numpy": "numpy",
            "scipy": "scipy", "matplotlib": "matplotlib", "canopen": "canopen",
            "tomli": "tomli"}


def test_every_library_the_packages_import_is_a_dependency():
    """`pip install .` must bring every library a command can import (python-control was
    only a test extra, so `rig reproduce` of a fresh install stopped at its LQG design)."""
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    block = text.split("dependencies = [", 1)[1].split("]", 1)[0]
    dists = {re.match(r"[A-Za-z0-9_.-]+", line.strip().strip('"')).group(0).lower()
             for line in block.splitlines() if line.strip().startswith('"')}
    provided = {PROVIDES.get(d, d.replace("-", "_")) for d in dists}
    missing = {top: sorted(mods) for top, mods in _third_party_imports().items()
               if top not in provided}
    assert not missing, missing
