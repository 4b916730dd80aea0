"""Hypothesis profiles. `ci` (set by .ci/run) draws the same examples on every run, so a CI
result can be reproduced exactly; a developer's run explores new examples each time."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
