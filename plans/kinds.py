"""Profile kinds and families: what kind of motion a recipe is, read from its meta.

Light on purpose (no solver imports), so that reading results and datasets does not load the
planners.
"""

from __future__ import annotations

from typing import Any, Final

from plans.recipe import Recipe

INDUSTRIAL_KINDS: Final = ("trapezoid", "cycloidal", "harmonic", "spline", "zv")
OPTIMISED_KINDS: Final = ("ocp.min_slosh", "ocp.time_optimal", "ocp.mixing")
KINDS: Final = INDUSTRIAL_KINDS + OPTIMISED_KINDS
"""The kinds an acquisition campaign draws (`plans.acquisition`)."""

_OCP_KINDS: Final = {"time": "ocp.time_optimal", "slosh": "ocp.min_slosh",
                     "mixing": "ocp.mixing"}


def family_of(kind: str) -> str:
    """"optimised" for optimal-control solutions (`ocp.*`), else "industrial"."""
    return "optimised" if kind.startswith("ocp.") else "industrial"


def kind_from_meta(meta: dict[str, Any]) -> str:
    """The profile kind a recipe's meta describes: the acquisition kind when it has one, else
    `ocp.<goal>` for optimal control, the shaper's name for a shaped profile, or the generator's
    name ("custom" when the meta says nothing)."""
    acquisition = meta.get("acquisition")
    if isinstance(acquisition, dict) and isinstance(acquisition.get("kind"), str):
        return str(acquisition["kind"])
    problem = meta.get("problem")
    if meta.get("generator") == "ocp" and isinstance(problem, dict):
        return _OCP_KINDS.get(str(problem.get("goal")), "ocp")
    shaper = meta.get("shaper")
    if isinstance(shaper, dict) and isinstance(shaper.get("kind"), str):
        return str(shaper["kind"])
    generator = meta.get("generator")
    return str(generator) if isinstance(generator, str) else "custom"


def kind_of(recipe: Recipe) -> str:
    """`kind_from_meta` of a recipe."""
    return kind_from_meta(recipe.meta)
