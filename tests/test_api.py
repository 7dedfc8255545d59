"""The public face: every name resolves, importing the package loads neither JAX nor MuJoCo, and
the modules import downwards only (the layer rule of mjx_imagine/__init__.py)."""

import ast
import importlib
import pathlib
import subprocess
import sys

import mjx_imagine

PACKAGE = pathlib.Path(mjx_imagine.__file__).parent
# Lower layers first; a module may import its own layer and those before it.
LAYERS = [
    {"errors", "io", "constants", "resources"},
    {"config", "terrain", "world", "robot", "task"},
    {"physics"},
    {"imagination", "render"},
    {"planning"},
    {"studies", "live"},
    {"cli", "plan", "trials", "consistency", "adapt", "realtime", "view"},
]


def layer(module: str) -> int:
    top = module.split(".")[1] if module.count(".") else "__init__"
    return next((i for i, names in enumerate(LAYERS) if top in names), len(LAYERS))


def imports(path: pathlib.Path):
    """The mjx_imagine modules a file imports, at any depth (outside `if __name__ == "__main__"`)."""
    tree = ast.parse(path.read_text())
    main_blocks = [n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)]
    skip = {id(n) for b in main_blocks for n in ast.walk(b)}
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("mjx_imagine"):
            if node.module == "mjx_imagine":
                for alias in node.names:
                    yield f"mjx_imagine.{alias.name}"
            else:
                yield node.module


# The subpackages: each names its face, the modules other packages may import, in its __all__.
PACKAGES = sorted(".".join(p.parent.relative_to(PACKAGE.parent).parts) for p in PACKAGE.rglob("__init__.py")
                  if p.parent != PACKAGE)


def face(package: str) -> list[str]:
    """A subpackage's __all__, read from its __init__.py without importing it."""
    tree = ast.parse((PACKAGE.parent / package.replace(".", "/") / "__init__.py").read_text())
    return next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == "__all__" for t in n.targets))


def imported_names(path: pathlib.Path):
    """Every mjx_imagine name a file imports, at any depth, as a dotted path: `from a.b import c`
    gives a.b.c (a module or a name in one), `import a.b` gives a.b."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("mjx_imagine"):
            yield from (f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names if alias.name.startswith("mjx_imagine."))


def test_every_package_names_its_face():
    for package in PACKAGES:
        names, folder = face(package), PACKAGE.parent / package.replace(".", "/")
        assert names == sorted(names), package
        for name in names:
            assert (folder / f"{name}.py").is_file() or (folder / name / "__init__.py").is_file(), \
                f"{package}.__all__ names {name}, which it does not hold"


def test_packages_and_benchmarks_import_only_a_packages_face():
    # A module's own tests may reach into it; the library and the benchmarks may not.
    faces = {package: face(package) for package in PACKAGES}
    files = [*PACKAGE.rglob("*.py"), *(PACKAGE.parent / "benchmarks").glob("*.py")]
    strays = []
    for path in files:
        me = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")
        for target in imported_names(path):
            for package in PACKAGES:
                if target.startswith(package + ".") and not (me + ".").startswith(package + "."):
                    if target[len(package) + 1:].split(".")[0] not in faces[package]:
                        strays.append(f"{me} -> {target}")
    assert not strays, strays


def test_every_public_name_resolves():
    # to the very object its module holds under the name the table gives
    for name in mjx_imagine.__all__:
        module, attribute = mjx_imagine._API[name]
        assert getattr(mjx_imagine, name) is getattr(importlib.import_module(module), attribute), name


def test_import_starts_neither_jax_nor_mujoco():
    # the package, and every subpackage's face
    code = (f"import sys, mjx_imagine, mjx_imagine.config, {', '.join(PACKAGES)}; "
            "print(sorted(m for m in ('jax', 'mujoco', 'ray') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_ray_is_loaded_only_by_a_sweep_on_ray():
    # The trials command and its Ray executor import without Ray: it is an optional extra.
    code = ("import sys, mjx_imagine.cli.trials, mjx_imagine.studies.trials.ray_executor; "
            "print('ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_modules_import_downwards_only():
    upward = []
    for path in PACKAGE.rglob("*.py"):
        if path.name == "__main__.py" or path.name == "__init__.py" and path.parent == PACKAGE:
            continue  # entry points and the lazy public face
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        me = ".".join(rel.parts).removesuffix(".__init__").removesuffix(".__main__")
        for target in imports(path):
            if target != "mjx_imagine.__version__" and layer(target) > layer(me):
                upward.append(f"{me} -> {target}")
    assert not upward, upward
