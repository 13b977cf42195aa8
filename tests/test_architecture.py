"""The one-way rule of the package (README, "Architecture"), checked as `make lint` checks it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import ROOT


def test_imports_follow_the_data_flow():
    """import-linter's contracts in pyproject.toml: each stage imports only the stages before it,
    and the pipeline never imports eval or cli."""
    lint_imports = Path(sys.executable).parent / "lint-imports"
    result = subprocess.run([str(lint_imports)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert "broken" not in result.stdout.split("Contracts:")[-1].replace("0 broken", "")
