"""Test-suite settings shared by every test module."""

import os
import warnings

from hypothesis import HealthCheck, settings

# "ci" is the default so that CI runs at least 200 examples per property;
# HYPOTHESIS_PROFILE=dev gives quicker local runs.
settings.register_profile(
    "ci", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("dev", max_examples=30, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", category=FutureWarning)
    import pypose  # noqa: F401  (pypose warns about torch.jit at import)

# the runtime, training, evaluation and paper tests' tiny scene and config (tests/workflow.py)
from tests.workflow import config_file, scene_root  # noqa: E402, F401
