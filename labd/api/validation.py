"""`recipe.validate`'s checks as a function: the same answer from the daemon and from
`labd validate`, which needs no daemon.

A recipe is checked against the limits (as `queue.add` checks it) and against the scheduler's
workspace: a recipe longer than the workspace could never run, wherever the arm starts.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import JsonValue, ValidationError

from labd.api.protocol import error_list
from labd.scheduler.placement import Workspace
from plans.recipe import Limits, Recipe


def recipe_report(data: Any, limits: Limits, workspace: Workspace) -> dict[str, JsonValue]:
    """{"valid": True, name, n_samples, duration_s, distance_m, peaks, s range} or
    {"valid": False, "errors": [{"loc", "msg", "type"}, …]}."""
    try:
        recipe = Recipe.model_validate(data, context={"limits": limits})
    except ValidationError as exc:
        return {"valid": False, "errors": error_list(exc, prefix=("recipe",))}
    if (misfit := workspace.misfit(recipe)) is not None:
        return {"valid": False, "errors": [{"loc": "recipe", "msg": misfit, "type": "workspace"}]}
    s, v, a = recipe.arrays
    return {"valid": True, "name": recipe.name, "n_samples": recipe.n_samples,
            "duration_s": recipe.duration, "distance_m": recipe.distance,
            "v_peak_m_s": float(np.abs(v).max()), "a_peak_m_s2": float(np.abs(a).max()),
            "s_range_m": [float(s.min()), float(s.max())]}
