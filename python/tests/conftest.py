"""Shared fixtures: the repository, the ``qrl`` binary the tests compare against."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def qrl_bin() -> pathlib.Path:
    """``qrl`` (``$QRL_BIN``, else the workspace's debug build, built when missing)."""
    path = pathlib.Path(os.environ.get("QRL_BIN", ROOT / "target" / "debug" / "qrl"))
    if not path.exists():
        subprocess.run(
            ["cargo", "build", "-p", "qrl-experiments", "--bin", "qrl"], cwd=ROOT, check=True
        )
    return path


def run_qrl(qrl: pathlib.Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Runs ``qrl ARGS`` and returns the finished process (text output)."""
    done = subprocess.run([str(qrl), *args], capture_output=True, text=True, cwd=ROOT)
    if check and done.returncode != 0:
        raise AssertionError(f"qrl {' '.join(args)} failed:\n{done.stderr}")
    return done


def qrl_json(qrl: pathlib.Path, *args: str) -> dict:
    """``qrl ARGS`` whose output is one JSON object."""
    return json.loads(run_qrl(qrl, *args).stdout)


def require(module: str, flag: str):
    """``module`` imported, or the test skipped with the reason, unless ``$flag`` is set
    (``.ci/python`` sets it), in which case a missing module fails the test."""
    if os.environ.get(flag):
        return __import__(module)
    return pytest.importorskip(module, reason=f"needs {module} (pip install -r python/requirements-test.txt); CI sets {flag}")
