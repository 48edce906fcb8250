"""Imports go downward only (DESIGN §10): no library layer reaches up into the runtime or the CLI."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "spikepingpong"
ABOVE = ("spikepingpong.runtime", "spikepingpong.cli", "spikepingpong.bench", "spikepingpong.eval")


def _imports(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names.append(node.module or "")
    return names


@pytest.mark.parametrize("layer", ["physics", "control", "spike", "perception", "sim", "data", "models", "training",
                                   "atomic.py", "constants.py", "geometry.py", "interfaces.py"])
def test_lower_layers_never_import_the_upper_ones(layer):
    target = PKG / layer
    files = [target] if target.suffix == ".py" else sorted(target.glob("*.py"))
    for path in files:
        bad = [n for n in _imports(path) if n.startswith(ABOVE)]
        assert not bad, f"{path.relative_to(PKG)} imports {bad}"
