"""``import geoloc`` bounds how long OpenMP threads spin while they wait, unless told otherwise."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PRINT = (
    "import os; {imports}; "
    "print(os.environ.get('GOMP_SPINCOUNT'), os.environ.get('OMP_WAIT_POLICY'))"
)
WAIT = ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")


@pytest.mark.parametrize(
    ("imports", "given", "seen"),
    [
        ("import geoloc", {}, "10000 None"),
        ("import geoloc", {"OMP_WAIT_POLICY": "ACTIVE"}, "None ACTIVE"),  # the user's choice
        ("import geoloc", {"GOMP_SPINCOUNT": "5"}, "5 None"),
        ("import torch; import geoloc", {}, "None None"),  # too late to matter: left alone
    ],
)
def test_spin_count(imports: str, given: dict[str, str], seen: str) -> None:
    env = {k: v for k, v in os.environ.items() if k not in WAIT} | given
    out = subprocess.run(
        [sys.executable, "-c", PRINT.format(imports=imports)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == seen


def test_given_environment_leaves_out_what_geoloc_set() -> None:
    env = {k: v for k, v in os.environ.items() if k not in WAIT}
    code = (
        "import os, geoloc; from geoloc._openmp import given_environment; "
        "print(os.environ['GOMP_SPINCOUNT'], given_environment().get('GOMP_SPINCOUNT'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["10000", "None"]
