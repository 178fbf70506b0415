"""The suite's hypothesis examples are repeatable: the loaded profile is derandomized, with no database."""

import os

import pytest
from hypothesis import settings

from . import test_contact_map, test_indirect


def test_hypothesis_runs_derandomized():
    if os.environ.get("HYPOTHESIS_PROFILE", "repeatable") != "repeatable":
        pytest.skip("HYPOTHESIS_PROFILE asks for fresh random examples")
    assert settings.default.derandomize is True
    assert settings.default.database is None
    # tests decorated with their own @settings(...) inherit it (the profile loads before they are defined)
    for test in (test_contact_map.test_property_reset, test_contact_map.test_property_closed_form):
        s = test._hypothesis_internal_use_settings
        assert s.derandomize is True and s.database is None and s.max_examples >= 200
    decorated = [f for f in vars(test_indirect).values() if hasattr(f, "_hypothesis_internal_use_settings")]
    assert decorated and all(f._hypothesis_internal_use_settings.derandomize for f in decorated)
