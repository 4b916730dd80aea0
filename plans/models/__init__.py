"""Sloshing models that predict the wall wave height η from the container's acceleration."""

from plans.models.msd import EXAMPLE_TANK, Fluid, MSDModel, Tank

__all__ = ["EXAMPLE_TANK", "Fluid", "MSDModel", "Tank"]
