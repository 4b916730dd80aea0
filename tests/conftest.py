"""Hypothesis profiles. `ci` (set by .ci/run) draws the same examples on every run, so a CI
result can be reproduced exactly; a developer's run explores new examples each time. And the
small datasets that the learning tests share."""

import os
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(scope="session")
def twin_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small `labd dataset synth` file of the default twin, shared by the learning tests."""
    from learning_data import synth_dataset

    return synth_dataset(tmp_path_factory.mktemp("twin-data"))


@pytest.fixture(scope="session")
def linear_twin_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same trials on the linear twin."""
    from learning_data import synth_dataset

    return synth_dataset(tmp_path_factory.mktemp("linear-data"), count=32, linear=True)
