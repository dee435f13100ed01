"""The tree's layers: no module imports a layer above its own, and reading results needs no
JAX."""

import ast
import pathlib
import subprocess
import sys

import twoobserve_jax

PACKAGE = pathlib.Path(twoobserve_jax.__file__).parent
# Bottom to top; a module may import its own layer and those below (docs/architecture.md).
LAYERS = [("options",), ("primitives", "world", "shards"), ("learners", "marl"), ("engine",), ("files",),
          ("analysis",), ("run",), ("processes",), ("api",), ("protocols",),
          ("cli", "__main__")]
RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}


def layer_of(module: str) -> str | None:
    """The layer of ``twoobserve_jax.X...`` (None for the package root itself)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def imports(path: pathlib.Path) -> set[str]:
    """Every ``twoobserve_jax`` module a file imports, at its top or inside a function."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("twoobserve_jax")}
        elif isinstance(node, ast.ImportFrom) and node.module \
                and node.module.startswith("twoobserve_jax"):
            found |= {_module(node.module, a.name) for a in node.names}
    return found


def _module(module: str, name: str) -> str:
    """``from MODULE import NAME``'s module: MODULE.NAME where that is a module or package."""
    candidate = PACKAGE.parent.joinpath(*f"{module}.{name}".split("."))
    return f"{module}.{name}" if candidate.with_suffix(".py").exists() or candidate.is_dir() \
        else module


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE.parent).with_suffix("")
        yield ".".join(relative.parts), path


def test_every_module_is_in_a_layer():
    unplaced = [name for name, _ in modules()
                if name != "twoobserve_jax.__init__" and layer_of(name) not in RANK]
    assert not unplaced


def test_no_module_imports_a_layer_above_its_own():
    upward = []
    for name, path in modules():
        own = layer_of(name)
        if own == "__init__":  # the package root: its version, flags and the map API
            continue
        for target in imports(path):
            other = layer_of(target)
            if other in (None, "__version__"):
                continue
            if RANK[other] > RANK[own]:
                upward.append(f"{name} imports {target}")
    assert not upward, "\n".join(upward)


def test_layers_of_one_rank_do_not_import_each_other():
    sideways = []
    for name, path in modules():
        own = layer_of(name)
        if own in ("__init__", "__main__"):  # __main__ is the command's entry: it runs cli
            continue
        for target in imports(path):
            other = layer_of(target)
            if other in RANK and other != own and RANK[other] == RANK[own]:
                sideways.append(f"{name} imports {target}")
    assert not sideways, "\n".join(sideways)


def _module_of(target: str) -> str:
    """The module a ``twoobserve_jax`` import names: a package means its __init__."""
    path = PACKAGE.parent.joinpath(*target.split("."))
    return f"{target}.__init__" if path.is_dir() else target


def test_no_modules_import_each_other_in_a_circle():
    graph = {name: {_module_of(t) for t in imports(path)} - {name} for name, path in modules()}
    done, on_path, circles = set(), [], []

    def visit(name):
        if name in on_path:
            circles.append(" -> ".join(on_path[on_path.index(name):] + [name]))
            return
        if name in done or name not in graph:
            return
        on_path.append(name)
        for target in sorted(graph[name]):
            if not target.endswith("__init__"):  # a package root reaches its own modules
                visit(target)
        on_path.pop()
        done.add(name)

    for name in sorted(graph):
        visit(name)
    assert not circles, "\n".join(circles)


def test_the_package_root_imports_only_what_needs_no_jax():
    assert imports(PACKAGE / "__init__.py") == {"twoobserve_jax.primitives.backend",
                                               "twoobserve_jax.world.gridmap",
                                               "twoobserve_jax.world.mapfile"}


def test_every_layer_folder_says_what_it_owns():
    for folder in sorted(p for p in PACKAGE.iterdir() if (p / "__init__.py").exists()):
        doc = ast.get_docstring(ast.parse((folder / "__init__.py").read_text()))
        assert doc and len(doc) > 80, folder.name


# Every module of files/ and analysis/, and what reading a result or a map needs besides.
READING = [*(f"twoobserve_jax.{path.parent.name}.{path.stem}"
             for folder in ("files", "analysis") for path in sorted((PACKAGE / folder).glob("*.py"))
             if path.stem != "__init__"),
           "twoobserve_jax.shards", "twoobserve_jax.world.tables", "twoobserve_jax.world.search",
           "twoobserve_jax.options", "twoobserve_jax.cli.parser"]


def test_reading_results_loads_no_jax():
    code = ("import sys\n" + "".join(f"import {m}\n" for m in READING)
            + "print(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


def test_the_engine_touches_no_files_and_no_processes():
    banned = {"os", "pathlib", "shutil", "tempfile", "subprocess", "multiprocessing", "signal"}
    for path in sorted((PACKAGE / "engine").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert not {a.name.split(".")[0] for a in node.names} & banned, path.name
            elif isinstance(node, ast.ImportFrom) and node.module:
                assert node.module.split(".")[0] not in banned, path.name
            elif isinstance(node, ast.Attribute):
                assert node.attr not in ("sleep", "open"), f"{path.name}: .{node.attr}"
