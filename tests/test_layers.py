"""The package's layers: utils < sim < data < models < train < eval < robot < policies < studies < the
application (the top-level package, cli, reproduce, doctor). A module imports only from its own layer or lower
ones, and never a private name (``_x``) of another package; lazy imports inside functions count too. The
studies (advae_hub.studies: the reproduction, the policy study) use every library layer; the command line
parses their settings and runs them, and a study never reaches up to it."""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "advae_hub"
LAYERS = ["utils", "sim", "data", "models", "train", "eval", "robot", "policies", "studies", "app"]
BOTTOM = {"advae_hub.paths", "advae_hub.errors"}  # plain helpers every layer may use


def layer_of(module: str) -> int:
    if module in BOTTOM:
        return 0
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in LAYERS:
        return LAYERS.index(parts[1])
    return LAYERS.index("app")


def package_of(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 and parts[1] in LAYERS else "advae_hub"


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    path = PKG.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").exists() or (path / "__init__.py").exists()


def imports(module: str, source: str, is_package: bool = False):
    """(imported module, imported names) for every advae_hub import in ``source``, relative ones resolved."""
    base = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("advae_hub"):
                    yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                target = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("advae_hub"):
                yield target, [a.name for a in node.names]


def violations(module: str, source: str, is_package: bool = False) -> list[str]:
    found = []
    me, my_pkg = layer_of(module), package_of(module)
    for target, names in imports(module, source, is_package):
        # ``from .. import reproduce`` imports a module by name: check the module too
        submodules = [f"{target}.{n}" for n in names if is_module(f"{target}.{n}")]
        for full in [target] + submodules:
            if layer_of(full) > me:
                found.append(f"{module} imports {full} from a higher layer ({LAYERS[layer_of(full)]} > {LAYERS[me]})")
        foreign = package_of(target) != my_pkg
        private_mod = [p for p in target.split(".")[1:] if p.startswith("_") and p != "__init__"]
        if foreign and private_mod:
            found.append(f"{module} imports the private module {target} of another package")
        if foreign:
            found += [f"{module} imports the private name {target}.{n}" for n in names if n.startswith("_")]
    return found


def test_no_module_imports_from_a_higher_layer_or_a_private_name_of_another_package():
    problems = []
    for path in sorted(PKG.rglob("*.py")):
        problems += violations(module_name(path), path.read_text(), path.name == "__init__.py")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    "module, source, expect",
    [
        ("advae_hub.models.zoo", "def f():\n    from ..train.trainer import train\n", "higher layer"),
        ("advae_hub.sim.renderer", "from .catalog import _obj_bounds\n", None),  # same package: allowed
        ("advae_hub.train.checkpoint", "from ..models._hub import save\n", "private module"),
        ("advae_hub.robot.env", "from ..sim.renderer import _mask\n", "private name"),
        ("advae_hub.data.writer", "import advae_hub.eval.evaluate\n", "higher layer"),
        ("advae_hub.eval.evaluate", "from ..models import zoo\n", None),
        ("advae_hub.eval.evaluate", "from .. import reproduce\n", "higher layer"),
        ("advae_hub.policies.training", "from ..studies.policy_study import run_row\n", "higher layer"),
        ("advae_hub.studies.policy_study", "def f():\n    from .. import cli\n", "higher layer"),
        ("advae_hub.studies.policy_study", "from ..policies.training import train_policy\n", None),
        ("advae_hub.reproduce", "from .studies.reproduction import *\n", None),
        ("advae_hub.reproduce", "from .studies.reproduction import _recipe\n", "private name"),
    ],
)
def test_the_layer_check_catches_what_it_should(module, source, expect):
    got = violations(module, source)
    assert (expect is None and not got) or (expect and any(expect in v for v in got)), got
