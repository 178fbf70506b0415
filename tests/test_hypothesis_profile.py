"""The suite's hypothesis examples are repeatable: the loaded profile is derandomized, with no database."""

import os

import pytest
from hypothesis import settings


def test_hypothesis_runs_derandomized():
    if os.environ.get("HYPOTHESIS_PROFILE", "repeatable") != "repeatable":
        pytest.skip("HYPOTHESIS_PROFILE asks for fresh random examples")
    assert settings.default.derandomize is True
    assert settings.default.database is None
