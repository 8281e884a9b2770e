"""What a method may see: nothing of the simulator. The methods, the interaction module, the semantic and
geometric paths and the robot's own code import nothing from ``dualmanip.sim`` and read no ``sim.data``;
the simulator reaches them only through the cell's interfaces (frames, masks, proprioception)."""

import ast
from pathlib import Path

import pytest

import dualmanip

PACKAGE = Path(dualmanip.__file__).parent
METHOD_SIDE = ["methods", "interaction", "semantic", "robot", "geometric"]
# The geometric path's training and evaluation render the simulator's scenes for labels and ground truth:
# they are not the run-time path.
NOT_RUN_TIME = {"geometric/training", "geometric/evaluation"}


def _modules():
    for part in METHOD_SIDE:
        for f in sorted((PACKAGE / part).rglob("*.py")):
            rel = f.relative_to(PACKAGE).as_posix()
            if not any(rel.startswith(p) for p in NOT_RUN_TIME):
                yield rel, f


@pytest.mark.parametrize(("rel", "path"), list(_modules()), ids=lambda x: x if isinstance(x, str) else "")
def test_method_side_code_imports_nothing_from_the_simulator(rel, path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            assert not node.module.startswith("dualmanip.sim"), f"{rel} imports {node.module}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                assert not alias.name.startswith("dualmanip.sim"), f"{rel} imports {alias.name}"
        elif isinstance(node, ast.Attribute) and node.attr == "data":
            base = node.value
            name = base.attr if isinstance(base, ast.Attribute) else getattr(base, "id", "")
            assert name != "sim", f"{rel} reads sim.data"


def test_the_scan_sees_every_method():
    names = {rel for rel, _ in _modules()}
    assert {"methods/dualmanip.py", "methods/rekep.py", "methods/interaction.py", "methods/clea.py"} <= names
