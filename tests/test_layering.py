"""DESIGN.md's one-way dependencies: sim <- perception/policy/safety/contingency <- system <- cli."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "monoavoid"
IMPORT = re.compile(r"^\s*(?:from|import)\s+monoavoid\.(\w+)", re.MULTILINE)
ALLOWED = {
    "sim": {"sim"},
    "perception": {"sim", "perception"},
    "contingency": {"sim", "contingency"},
    "policy": {"sim", "perception", "policy"},
    "safety": {"sim", "perception", "policy", "safety"},
    "system": {"sim", "perception", "policy", "safety", "contingency", "system"},
}


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_layers_import_only_downwards(layer):
    wrong = []
    for path in sorted((PACKAGE / layer).glob("*.py")):
        for imported in IMPORT.findall(path.read_text()):
            if imported in ALLOWED and imported not in ALLOWED[layer]:
                wrong.append(f"{path.name} imports monoavoid.{imported}")
    assert not wrong, f"{layer} must not import upwards: {wrong}"
