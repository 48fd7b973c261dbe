"""The package's shape: stages layered in the order data flows and no import cycle between the files
of a stage (the import-linter contracts in pyproject.toml), and lint / format checks that CI runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from importlinter import api as importlinter_api

REPO = Path(__file__).resolve().parents[1]


def _lint_imports(cwd: Path) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name("lint-imports")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "importlinter.cli"]
    return subprocess.run([*cmd, "--no-cache"], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_import_contracts_are_kept():
    proc = _lint_imports(REPO)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "2 kept, 0 broken" in proc.stdout


def test_layers_list_every_stage_of_the_package():
    """A new sub-package must take its place in the layers (otherwise nothing checks its imports)."""
    config = importlinter_api.read_configuration(str(REPO / "pyproject.toml"))
    layers = next(c for c in config["contracts_options"] if c["type"] == "layers")["layers"]
    stages = {
        f"ultrasodm.{p.stem if p.is_file() else p.name}"
        for p in (REPO / "src" / "ultrasodm").iterdir()
        if (p.is_dir() and (p / "__init__.py").exists()) or (p.suffix == ".py" and p.stem != "__init__")
    }
    assert stages == set(layers)


def test_a_backward_import_breaks_the_contract(tmp_path):
    """The check can fail: the same contracts on a copy of the package where the lowest stage imports
    a higher one (and two files of a stage import each other) report both contracts broken."""
    import shutil

    shutil.copytree(REPO / "src", tmp_path / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    utils = tmp_path / "src" / "ultrasodm" / "core" / "utils.py"
    utils.write_text(utils.read_text() + "\nimport ultrasodm.data.io  # noqa\n")
    geometry = tmp_path / "src" / "ultrasodm" / "core" / "geometry.py"
    geometry.write_text(geometry.read_text() + "\nimport ultrasodm.core.utils  # noqa\n")
    (tmp_path / "src" / "ultrasodm" / "core" / "utils.py").write_text(
        utils.read_text() + "\nimport ultrasodm.core.geometry  # noqa\n"
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; sys.path.insert(0, 'src'); from importlinter.cli import lint_imports_command; "
            "sys.argv = ['lint-imports', '--no-cache']; lint_imports_command()",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode != 0
    assert "0 kept, 2 broken" in proc.stdout, proc.stdout[-3000:]


def _tool(name: str) -> str:
    script = Path(sys.executable).with_name(name)
    return str(script) if script.exists() else name


def test_code_is_linted_and_formatted():
    """ruff (lint + format) and snakefmt, configured in pyproject.toml, find nothing to change, and
    `snakemake --lint` finds nothing to say: what .ci/run checks first, kept in the suite too."""
    for cmd in (
        ["ruff", "check", "."],
        ["ruff", "format", "--check", "."],
        ["snakefmt", "--check", "Snakefile", "rules"],
    ):
        proc = subprocess.run([_tool(cmd[0]), *cmd[1:]], cwd=REPO, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"{' '.join(cmd)}:\n{proc.stdout[-3000:]}{proc.stderr[-2000:]}"
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", "--lint", "--cores", "1", "--directory", str(REPO)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0 and "good condition" in proc.stdout + proc.stderr, (
        proc.stdout[-3000:] + proc.stderr[-3000:]
    )
