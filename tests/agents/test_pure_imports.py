"""The paper's maths stay pure: these modules import no middleware, clock or logging."""

import ast
from pathlib import Path

import pytest

from tests.conftest import ROOT

PURE = ["agents/laws.py", "agents/trajectory.py", "agents/controller.py", "agents/agreement.py",
        "agents/consensus.py", "agents/avoidance.py", "world/geometry.py",
        "world/kinematics.py", "world/metrics.py", "world/reference.py", "world/faults.py"]
FORBIDDEN = {"zenoh", "rerun", "msgpack", "time", "logging", "bus", "launcher"}


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("module", PURE)
def test_pure_module_imports_no_middleware(module):
    assert not (_imports(ROOT / module) & FORBIDDEN)
