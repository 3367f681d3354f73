"""docs/DESIGN.md's one-way dependencies: sim <- features <- perception <- policy/safety/contingency <- system <- cli.

The components (perception, policy, safety, contingency) import only the simulator, the 160-vector features,
the weights plumbing (weights_io, registry) and themselves. One exception: the policy's trainer builds the depth
CNN (perception) for training on estimated depth, the depth the policy flies on. Only `system` puts components
together, and only `cli` sits above it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "monoavoid"
IMPORT = re.compile(r"^\s*(?:from|import)\s+monoavoid\.(\w+)", re.MULTILINE)
PLUMBING = {"_gl", "figures", "weights_io", "registry"}
ALLOWED = {
    "sim": {"sim", "_gl"},
    "features": {"sim"},
    "perception": {"sim", "features", "perception", *PLUMBING},
    "contingency": {"sim", "features", "contingency", *PLUMBING},
    "policy": {"sim", "features", "perception", "policy", *PLUMBING},
    "safety": {"sim", "features", "safety", *PLUMBING},
    "system": {"sim", "features", "perception", "policy", "safety", "contingency", "system", *PLUMBING},
    "registry": {"weights_io"},
    "weights_io": set(),
}


def _modules(layer: str) -> list[Path]:
    folder = PACKAGE / layer
    return sorted(folder.glob("*.py")) if folder.is_dir() else [PACKAGE / f"{layer}.py"]


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_layers_import_only_downwards(layer):
    wrong = []
    for path in _modules(layer):
        for imported in IMPORT.findall(path.read_text()):
            if imported not in ALLOWED[layer]:
                wrong.append(f"{path.name} imports monoavoid.{imported}")
    assert not wrong, f"{layer} may import only {sorted(ALLOWED[layer])}: {wrong}"


def test_every_module_belongs_to_a_layer():
    top = {p.stem for p in PACKAGE.glob("*.py")} | {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    assert top - set(ALLOWED) <= {"__init__", "cli", "_gl", "figures"}, top - set(ALLOWED)
