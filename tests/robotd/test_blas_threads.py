"""The daemon's processes run numpy's BLAS on one thread unless the operator says otherwise."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROBE = "import os, robotd, numpy; print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])"


def probe(env_extra: dict[str, str]) -> str:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")} | env_extra
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env=env, capture_output=True, text=True, check=True)
    return out.stdout.strip()


def test_importing_robotd_limits_blas_to_one_thread() -> None:
    assert probe({}) == "1 1"


def test_an_operator_setting_wins() -> None:
    assert probe({"OPENBLAS_NUM_THREADS": "2"}) == "2 1"
