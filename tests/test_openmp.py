"""``import geoloc`` leaves the process alone; the ``geoloc`` program bounds OpenMP's spinning."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

WAIT = ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")
SHOW = "print(os.environ.get('GOMP_SPINCOUNT'), os.environ.get('OMP_WAIT_POLICY'))"


def _run(code: str, given: dict[str, str] | None = None) -> str:
    env = {k: v for k, v in os.environ.items() if k not in WAIT} | (given or {})
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return done.stdout.strip()


def test_importing_geoloc_changes_nothing_and_loads_no_torch() -> None:
    code = f"import os, sys, geoloc, geoloc.__main__; print('torch' in sys.modules); {SHOW}"
    assert _run(code).splitlines() == ["False", "None None"]


def test_importing_geometry_shows_no_pypose_deprecation() -> None:
    done = subprocess.run(
        [sys.executable, "-W", "always", "-c", "import geoloc.geometry"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "torch.jit.script" not in done.stderr, done.stderr


PROGRAM = (
    "import os\nfrom geoloc.__main__ import main\ntry:\n    main(['--version'])\n"
    f"except SystemExit:\n    pass\n{SHOW}"
)


@pytest.mark.parametrize(
    ("given", "seen"),
    [
        ({}, "10000 None"),
        ({"OMP_WAIT_POLICY": "ACTIVE"}, "None ACTIVE"),  # the user's choice stands
        ({"GOMP_SPINCOUNT": "5"}, "5 None"),
    ],
)
def test_the_geoloc_program_bounds_spin_waiting(given: dict[str, str], seen: str) -> None:
    assert _run(PROGRAM, given).splitlines()[-1] == seen


def test_too_late_after_torch_is_left_alone() -> None:
    code = f"import os, torch\nfrom geoloc.openmp import bound_spin_waiting\nbound_spin_waiting()\n{SHOW}"
    assert _run(code) == "None None"


def test_given_environment_leaves_out_what_geoloc_set() -> None:
    code = (
        "import os\nfrom geoloc.openmp import bound_spin_waiting, given_environment\n"
        "bound_spin_waiting()\n"
        "print(os.environ['GOMP_SPINCOUNT'], given_environment().get('GOMP_SPINCOUNT'))"
    )
    assert _run(code).split() == ["10000", "None"]
