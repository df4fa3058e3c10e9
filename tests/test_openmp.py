"""``import geoloc`` makes OpenMP threads sleep while they wait, unless told otherwise."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PRINT = "import os; {imports}; print(os.environ.get('OMP_WAIT_POLICY'))"


@pytest.mark.parametrize(
    ("imports", "given", "seen"),
    [
        ("import geoloc", None, "PASSIVE"),
        ("import geoloc", "ACTIVE", "ACTIVE"),  # the user's choice stands
        ("import torch; import geoloc", None, "None"),  # too late to matter: left alone
    ],
)
def test_wait_policy(imports: str, given: str | None, seen: str) -> None:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if given is not None:
        env["OMP_WAIT_POLICY"] = given
    out = subprocess.run(
        [sys.executable, "-c", PRINT.format(imports=imports)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == seen


def test_given_environment_leaves_out_what_geoloc_set() -> None:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    code = (
        "import os, geoloc; from geoloc._openmp import given_environment; "
        "print(os.environ['OMP_WAIT_POLICY'], given_environment().get('OMP_WAIT_POLICY'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["PASSIVE", "None"]
