"""scripts/lint.sh fails on what it is there to catch (issue 16): a misformatted C file, a clang-tidy finding
(a bug pattern; a function over 80 lines), a ruff finding and a type error each make it exit 1 and name the
step, while the same small tree without the fault passes. Every case runs on a temporary copy (CS_LINT_ROOT)
holding the repository's own .clang-format, .clang-tidy and pyproject.toml, so what is checked is the real
configuration, and no bad file ever lands in the tree."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from harness.node import REPO_ROOT

LINT = REPO_ROOT / "scripts" / "lint.sh"

GOOD_C = """#include <stdint.h>

static int32_t twice(int32_t v) {
    return 2 * v;
}

int32_t cs_lint_probe(int32_t v) {
    if (v > 0) {
        return twice(v);
    }
    return 0;
}
"""
BAD_FORMAT_C = GOOD_C.replace("    return 2 * v;", "  return 2*v;")
# bugprone-suspicious-memset-usage: the fill value and the length swapped.
BAD_TIDY_C = GOOD_C + """
#include <string.h>

void cs_lint_clear(char *buf) {
    memset(buf, sizeof(int32_t), 0);
}
"""
# readability-function-size: a function of 85 lines, over the house limit of 80 (.clang-tidy).
BAD_LENGTH_C = GOOD_C + "\nint32_t cs_lint_long(int32_t v) {\n" + "".join(
    f"    v += {i};\n" for i in range(85)) + "    return v;\n}\n"

GOOD_PY = '''"""A probe module for the lint test."""

from __future__ import annotations


def twice(v: int) -> int:
    return 2 * v
'''
BAD_RUFF_PY = GOOD_PY.replace("annotations\n", "annotations\n\nimport os\n")  # F401: imported, never used
BAD_TYPE_PY = GOOD_PY + '''

def broken() -> int:
    return twice("two")
'''


def make_tree(tmp_path: Path, c_text: str = GOOD_C, py_text: str = GOOD_PY) -> Path:
    """A small tree laid out like the repository (src/, harness/) with its lint settings."""
    root = tmp_path / "tree"
    (root / "src").mkdir(parents=True)
    (root / "harness").mkdir()
    for name in (".clang-format", ".clang-tidy", "pyproject.toml"):
        shutil.copy(REPO_ROOT / name, root / name)
    (root / "src" / "cs_lint_probe.c").write_text(c_text)
    (root / "harness" / "__init__.py").write_text('"""Probe package."""\n')
    (root / "harness" / "probe.py").write_text(py_text)
    return root


def compile_database(root: Path, build: Path) -> None:
    """What CMAKE_EXPORT_COMPILE_COMMANDS writes, for the one probe source (the project's warning flags)."""
    build.mkdir(exist_ok=True)
    src = root / "src" / "cs_lint_probe.c"
    entry = {"directory": str(build), "file": str(src),
             "command": f"cc -std=c11 -Wall -Wextra -Wconversion -c {src} -o {build / 'probe.o'}"}
    (build / "compile_commands.json").write_text(json.dumps([entry]))


def lint(root: Path, build: Path, steps: str, *extra: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, CS_LINT_ROOT=str(root), CS_BUILD_DIR=str(build), CS_LINT_C="1",
               CS_PYTHON=sys.executable)
    return subprocess.run([str(LINT), "--steps", steps, *extra], env=env, capture_output=True, text=True,
                          timeout=600, check=False)


def test_a_clean_tree_passes(tmp_path: Path) -> None:
    root = make_tree(tmp_path)
    compile_database(root, tmp_path / "build")
    res = lint(root, tmp_path / "build", "format,tidy,ruff,mypy")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "lint: ok" in res.stdout


@pytest.mark.parametrize("step, c_text, py_text, says", [
    ("format", BAD_FORMAT_C, GOOD_PY, "cs_lint_probe.c"),
    ("tidy", BAD_TIDY_C, GOOD_PY, "bugprone-suspicious-memset-usage"),
    ("tidy", BAD_LENGTH_C, GOOD_PY, "readability-function-size"),
    ("ruff", GOOD_C, BAD_RUFF_PY, "F401"),
    ("mypy", GOOD_C, BAD_TYPE_PY, "arg-type"),
])
def test_each_fault_fails_its_step(tmp_path: Path, step: str, c_text: str, py_text: str, says: str) -> None:
    root = make_tree(tmp_path, c_text, py_text)
    compile_database(root, tmp_path / "build")
    res = lint(root, tmp_path / "build", step)
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    assert f"FAILED: {step}" in res.stderr and says in out, out


def test_fix_formats_c_and_applies_ruff_fixes(tmp_path: Path) -> None:
    """--fix leaves a tree that passes: clang-format rewrites the C file, ruff drops the unused import."""
    root = make_tree(tmp_path, BAD_FORMAT_C, BAD_RUFF_PY)
    res = lint(root, tmp_path / "build", "format,ruff", "--fix")
    assert res.returncode == 0, res.stdout + res.stderr
    assert (root / "src" / "cs_lint_probe.c").read_text() == GOOD_C
    assert "import os" not in (root / "harness" / "probe.py").read_text()


def test_the_c_steps_are_off_until_switched_on(tmp_path: Path) -> None:
    """CS_LINT_C=0 skips format and tidy, and says so."""
    root = make_tree(tmp_path, BAD_FORMAT_C)
    env = dict(os.environ, CS_LINT_ROOT=str(root), CS_BUILD_DIR=str(tmp_path / "build"), CS_LINT_C="0",
               CS_PYTHON=sys.executable)
    res = subprocess.run([str(LINT), "--steps", "format,ruff"], env=env, capture_output=True, text=True,
                         timeout=600, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "format skipped (CS_LINT_C=0" in res.stdout
