"""The command's dataset, model and variant choices are the registries' names, and its version
is the package's."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

import geoloc
from geoloc._version import __version__
from geoloc.cli import build_parser, main
from geoloc.data import DATASETS
from geoloc.models import MODELS
from geoloc.runtime.config import MODEL_NAMES
from geoloc.runtime.variants import VARIANTS


def _choices(command: str) -> dict[str, list[str]]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {
        a.option_strings[0]: list(a.choices)
        for a in sub.choices[command]._actions
        if a.option_strings and a.choices is not None
    }


@pytest.mark.parametrize("command", ["inspect", "train", "eval"])
def test_dataset_choices_are_the_registry(command: str) -> None:
    assert _choices(command)["--dataset"] == list(DATASETS)


def test_model_and_variant_choices_are_the_registries() -> None:
    choices = _choices("train")
    assert choices["--model"] == list(MODELS) == list(MODEL_NAMES)
    assert choices["--variant"] == list(VARIANTS)


def test_parsing_the_choices_needs_no_network() -> None:
    # MODEL_NAMES stands in for geoloc.models.MODELS so that `geoloc --help` imports no network.
    code = "import sys, geoloc.cli; sys.exit('geoloc.models' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert geoloc.__version__ == __version__
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"geoloc {__version__}"
