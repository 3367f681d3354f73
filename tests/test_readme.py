"""The README's Python example runs as printed, and the commands it names exist."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _api_example() -> str:
    text = README.read_text()
    match = re.search(r"<!-- api-example -->\n```python\n(.*?)\n```", text, re.DOTALL)
    assert match, "README.md lost its `<!-- api-example -->` Python block"
    return match.group(1)


def test_the_readme_example_is_short():
    assert len(_api_example().splitlines()) <= 15


@pytest.mark.slow
def test_the_readme_example_runs_as_printed():
    out = subprocess.run([sys.executable, "-c", _api_example()], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    first, systems, weights = out.stdout.strip().splitlines()
    outcome, steps, *_ = first.split()
    assert outcome in ("completed", "collision", "out_of_bounds", "timeout") and int(steps) > 0
    assert "hybrid-expert" in systems and "policy" in weights and "depth" in weights


def test_every_cli_command_the_readme_names_exists():
    from monoavoid.cli import build_parser

    commands = set(build_parser()._subparsers._group_actions[0].choices)  # type: ignore[union-attr]
    named = set(re.findall(r"`monoavoid ([a-z][a-z-]+)", README.read_text()))
    assert named and named <= commands, named - commands
