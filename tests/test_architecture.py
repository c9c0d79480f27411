"""The tree says the architecture: the layers, checked over the import graph, and what each layer may touch.

Layers, lowest first: ``core`` (numerics: arrays in, arrays out) and ``data`` (the synthetic generators) <
``io`` (files) < ``run`` (configs, the store, the runner) < ``cli`` (the command, its plots and pages).  A
module imports only its own layer and the ones below; the front ends of the library, the estimator and
the deformation's API (``deformation``), sit on the core alone; the top-level utilities (``errors``, ``_version``, ``extras``, ``params``) are open to every layer above the
core, and the core imports none of them.
"""

import ast
import os
import re

import pytest

import sakecli

PACKAGE = os.path.dirname(os.path.abspath(sakecli.__file__))
ROOT = os.path.dirname(PACKAGE)

#: the layers' ranks: a module may import its own rank and any lower one
RANK = {"core": 0, "data": 1, "io": 2, "run": 3, "cli": 4}
#: the modules at the top of the package (each its own role)
TOP_LEVEL = {"__init__", "__main__", "_version", "errors", "extras", "params", "estimator", "deformation"}
#: top-level modules every layer above the core may import
UTILITIES = {"sakecli", "sakecli._version", "sakecli.errors", "sakecli.extras", "sakecli.params"}
#: the longest a module may be, and the ones that are longer with the reason
MAX_LINES = 600
LONG = {
    "core/kernels/local.py": "the compiled local geometry and the pieces the compiled placement calls: its kernels "
    "share scratch buffers and inline each other",
}
#: names that mean a file or a folder is touched
PATH_MODULES = {"shutil", "zarr", "tempfile", "glob", "pathlib", "h5py"}


def _modules():
    """{dotted name: path} of every module of the package."""
    found = {}
    for folder, dirs, files in os.walk(PACKAGE):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                found[rel[: -len(".__init__")] if rel.endswith(".__init__") else rel] = path
    return found


MODULES = _modules()


def _imports(module, path):
    """Every sakecli module ``module`` imports, at the top or inside a function (dotted names)."""
    tree = ast.parse(open(path, encoding="utf-8").read())
    package = module if path.endswith("__init__.py") else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "sakecli")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base.split(".")[0] != "sakecli":
                continue
            for alias in node.names:  # `from . import x` imports the module x
                found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base)
    return found


def _layer(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in RANK) else "top"


def test_every_module_is_in_a_layer_or_one_of_the_top_level_modules():
    top = {m.split(".")[1] for m in MODULES if m.count(".") == 1 and _layer(m) == "top"}
    assert top <= TOP_LEVEL, f"modules at the top of the package outside the layers: {sorted(top - TOP_LEVEL)}"
    layers = {m.split(".")[1] for m in MODULES if m.count(".") >= 1 and _layer(m) != "top"}
    assert layers == set(RANK)


def test_each_layer_imports_only_itself_and_the_layers_below():
    upward = []
    for module, path in MODULES.items():
        layer = _layer(module)
        for target in _imports(module, path):
            other = _layer(target)
            if layer in RANK and other in RANK and RANK[other] > RANK[layer]:
                upward.append(f"{module} -> {target}")
    assert not upward, "imports of a higher layer:\n" + "\n".join(sorted(upward))


def test_the_core_imports_nothing_outside_the_core():
    outside = [
        f"{module} -> {target}"
        for module, path in MODULES.items()
        if _layer(module) == "core"
        for target in _imports(module, path)
        if _layer(target) != "core"
    ]
    assert not outside, "the core imports:\n" + "\n".join(sorted(outside))


@pytest.mark.parametrize("front", ["sakecli.estimator", "sakecli.deformation"])
def test_the_estimator_and_the_deformation_api_sit_on_the_core(front):
    allowed = {"core", "data"}
    wrong = sorted(t for t in _imports(front, MODULES[front]) if _layer(t) in RANK and _layer(t) not in allowed)
    assert not wrong, f"{front} imports {wrong}"


def test_nothing_below_the_command_line_imports_it():
    users = [
        f"{module} -> {target}"
        for module, path in MODULES.items()
        if _layer(module) != "cli" and module not in ("sakecli", "sakecli.__main__")
        for target in _imports(module, path)
        if _layer(target) == "cli"
    ]
    assert not users, "\n".join(users)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _layer(m) == "core"))
def test_no_module_of_the_core_touches_a_file(module):
    tree = ast.parse(open(MODULES[module], encoding="utf-8").read())
    touched = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            touched += [a.name for a in node.names if a.name.split(".")[0] in PATH_MODULES]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] in PATH_MODULES:
            touched.append(node.module)
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "os":
            if node.attr in (
                "path",
                "remove",
                "unlink",
                "rename",
                "replace",
                "makedirs",
                "mkdir",
                "listdir",
                "scandir",
            ):
                touched.append(f"os.{node.attr}")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "open":
            touched.append("open()")
    assert not touched, f"{module} touches files: {sorted(set(touched))}"


def test_no_private_name_is_imported_from_another_module():
    crossing = []
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("sakecli")):
                crossing += [
                    f"{module}: {a.name}" for a in node.names if a.name.startswith("_") and a.name != "__version__"
                ]
    assert not crossing, "private names imported across modules:\n" + "\n".join(crossing)


def test_no_module_is_longer_than_the_limit_unless_it_says_why():
    long = {}
    for path in MODULES.values():
        rel = os.path.relpath(path, PACKAGE).replace(os.sep, "/")
        with open(path, encoding="utf-8") as fh:
            count = sum(1 for _ in fh)
        if count > MAX_LINES:
            long[rel] = count
    assert set(long) <= set(LONG), f"modules over {MAX_LINES} lines: {sorted(set(long) - set(LONG))}"
    shorter = sorted(set(LONG) - set(long))
    assert not shorter, f"no longer long, take them off the list: {shorter}"


def test_the_readme_architecture_names_every_package_of_the_tree():
    text = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    section = re.search(r"^## Architecture\n(.*?)(?=^## )", text, re.S | re.M)
    assert section, "README.md has no Architecture section"
    packages = {os.path.basename(os.path.dirname(p)) for p in MODULES.values() if p.endswith("__init__.py")}
    missing = sorted(p for p in packages if p + "/" not in section.group(1))
    assert not missing, f"README's Architecture does not name {missing}"


def _sakecli_imports(path, package):
    """(line, module, name or None) of every import of sakecli in the file at ``path``; ``package`` is the
    dotted package the file sits in (relative imports resolve against it), or None outside the package."""
    found = []
    for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name, None) for a in node.names if a.name.split(".")[0] == "sakecli"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if package is None:
                    continue
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module.split(".")[0] == "sakecli":
                found += [(node.lineno, module, a.name) for a in node.names if a.name != "*"]
    return found


def _repository_python_files():
    """{path: dotted package or None} of every Python file of the repository (the package, tests, benchmarks,
    data scripts, docs)."""
    files = {}
    for folder, dirs, names in os.walk(ROOT):
        dirs[:] = [d for d in dirs if not d.startswith((".", "_")) and d not in {"build", "dist", "node_modules"}]
        rel = os.path.relpath(folder, ROOT)
        package = None if rel.split(os.sep)[0] != "sakecli" else rel.replace(os.sep, ".")
        files.update({os.path.join(folder, n): package for n in names if n.endswith(".py")})
    return files


def test_every_import_of_sakecli_in_the_repository_resolves():
    """A moved or renamed function breaks the imports that name it, also the ones inside a function body
    (``sake compile``, the benchmarks), which run only when that code runs."""
    import importlib

    broken = []
    for path, package in sorted(_repository_python_files().items()):
        for line, module, name in _sakecli_imports(path, package):
            where = f"{os.path.relpath(path, ROOT)}:{line}"
            try:
                found = importlib.import_module(module)
            except ImportError as exc:
                broken.append(f"{where} {module}: {exc}")
                continue
            if name is not None and not hasattr(found, name):
                try:
                    importlib.import_module(f"{module}.{name}")
                except ImportError:
                    broken.append(f"{where} {module} has no {name}")
    assert not broken, "imports that fail:\n" + "\n".join(broken)
