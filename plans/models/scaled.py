"""The MSD model with its modal parameters scaled: what a parameter-tuning model predicts.

The learned tuning model (`plans.models.learned`, seed §2.3) gives per-trajectory factors on
ω_n, ζ and the η gains and on the fill height (`plans.models.kernel.Scalings`). For one fixed set
of factors the model is still linear, so a `ScaledMSDModel` can stand wherever an `MSDModel` does,
in particular in the convex planners, which then stay exact.

The learned transport delay is a pure time shift of η and is left out: it moves the peak inside
a window, not its height, so planning for |η| ≤ η_max without it is planning for the same bound.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from pydantic import Field

from plans.models.kernel import Scalings
from plans.models.msd import FloatArray, MSDModel

_Factor = Field(default=1.0, gt=0, allow_inf_nan=False)


class ScaledMSDModel(MSDModel):
    """`MSDModel` with ω_n × `frequency_scale`, ζ × `damping_scale` and η gains × `gain_scale`.

    A fill-height correction is carried by the tank itself (see `from_scalings`): it moves every
    ω_n and gain through tanh(k_n·h) exactly as the kernel does.
    """

    frequency_scale: float = _Factor
    damping_scale: float = _Factor
    gain_scale: float = _Factor

    @classmethod
    def from_scalings(cls, model: MSDModel, scalings: Scalings, index: int = 0) -> ScaledMSDModel:
        """The model under row `index` of `scalings` (arrays of shape (B,))."""
        pick = {name: float(np.asarray(value).reshape(-1)[index])
                for name, value in scalings._asdict().items()}
        tank = model.tank.model_copy(
            update={"fill_height": model.tank.fill_height * pick["fill_height"]})
        base = model.model_dump(exclude={"tank"})
        base = {k: v for k, v in base.items()
                if k not in ("frequency_scale", "damping_scale", "gain_scale")}
        return cls(tank=tank, frequency_scale=pick["frequency"], damping_scale=pick["damping"],
                   gain_scale=pick["gain"], **base)

    @cached_property
    def omega(self) -> FloatArray:
        """ω_n (rad/s) of the scaled model."""
        return super().omega * self.frequency_scale

    @cached_property
    def zeta(self) -> FloatArray:
        """ζ_n of the scaled model."""
        return super().zeta * self.damping_scale

    @cached_property
    def eta_gain(self) -> FloatArray:
        """η_n/x_n (m/m) of the scaled model."""
        return super().eta_gain * self.gain_scale
