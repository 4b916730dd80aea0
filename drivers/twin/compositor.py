"""Frames of the twin's renderer at camera speed, put together from pieces it rendered once.

`drivers.twin.render` draws a frame exactly, in tens of milliseconds; the synthetic camera needs
a 1920×400 frame in well under 2 ms (3× the 180 fps camera on one core). Inside the flask the
renderer's picture is separable: the backlight and droplets G(y, x) times a transmission that
depends only on the depth below the surface line, T(y − e(x)). So the compositor asks the renderer,
once, for

- G (the lit, empty flask: the spec with the liquid made as bright as the air),
- T sampled at `phases` sub-pixel offsets (a narrow strip whose line climbs 1/phases px per column),
- a bank of noisy "all air" and "all liquid" frames, drawn with the renderer's own noise model,

and composes each frame as liquid + (air − liquid)·w(depth), with w = 1 above the surface band and
0 below it, computed only inside the band. The ground truth is the renderer's `ground_truth`, so
it stays exact. What is approximated: the edge width ignores the tilt's √(1 + m²) widening, the
surface position is rounded to 1/phases px per column, and the noise is drawn from a bank of
`bank_size` realisations per side instead of afresh. A spec with a meniscus is refused (its
per-column lift is not separable); render it with `render_frame`.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from numpy.typing import NDArray

from drivers.twin.render import (
    GroundTruth,
    LightProfile,
    RenderSpec,
    ground_truth,
    render_frame,
    render_mean,
)

FloatArray = NDArray[np.float64]

_STEP_TOLERANCE = 1e-4
"""How far w may be from a clean 0/1 step and still count as outside the surface band."""


class SurfaceCompositor:
    """Fast frames for one `spec`: `frame(eta_m, rng)` → (Mono8 image, exact ground truth)."""

    def __init__(self, spec: RenderSpec, *, phases: int = 64, bank_size: int = 8,
                 seed: int = 0) -> None:
        if spec.meniscus is not None:
            raise ValueError("the compositor cannot draw a meniscus; use render_frame for it")
        if phases < 2 or bank_size < 1:
            raise ValueError(f"need phases ≥ 2 and bank_size ≥ 1, got {phases}, {bank_size}")
        self.spec = spec
        self.phases = phases
        height, width = spec.height_px, spec.width_px
        self._liquid_level = spec.dark_dn / spec.bright_dn if spec.bright_dn > 0 else 0.0
        self._profile, self._band_start = self._tabulate_profile()
        self._band_rows = self._profile.shape[1]
        # Band weights as (band row, phase), with one extra all-zero phase for the wall columns.
        self._weights = np.zeros((self._band_rows, phases + 1), dtype=np.float32)
        self._weights[:, :phases] = self._profile.T
        left, right = spec.wall_columns
        columns = np.arange(width)
        self._inside = (columns >= left) & (columns <= right)
        self._columns = columns.astype(np.float64)
        # The banks carry `pad` spare rows above and below, so that the surface band can always
        # be written whole, even where it leaves the ROI, without masking indices.
        self._pad = self._band_rows + 1
        self._image_rows = np.arange(self._pad, self._pad + height, dtype=np.int16)[:, None]
        rng = np.random.default_rng(seed)
        self._air_bank, self._liquid_bank = self._noisy_banks(rng, bank_size)
        self._band_flat = (np.arange(self._band_rows, dtype=np.int64)[:, None] * width
                           + np.arange(width, dtype=np.int64)[None, :])

    def _tabulate_profile(self) -> tuple[FloatArray, int]:
        """w[phase, k]: the air fraction at row floor(e) + band_start + k for an edge at
        e = floor(e) + phase/phases, from a renderer strip whose line climbs 1/phases per column."""
        spec = self.spec
        strip_height = 512
        rest = strip_height / 2
        strip = dataclasses.replace(
            spec, width_px=self.phases, height_px=strip_height, rest_row_px=rest,
            tank_centre_px=0.0, tank_length_m=1e6 * spec.pixel_size_m, light=LightProfile(),
            noise=None, droplets=None, meniscus=None)
        # image_slope = −axis_sign·2η/L must be −1/phases so that column j's edge is rest − j/P;
        # column j then samples the profile with the edge at phase (P − j) mod P above row rest.
        eta = strip.axis_sign * strip.tank_length_m / (2 * self.phases)
        mean, truth = render_mean(strip, eta)
        transmission = mean / spec.bright_dn
        w = (transmission - self._liquid_level) / (1.0 - self._liquid_level)
        edges = truth.rows(np.arange(self.phases))
        depth_step = np.where(np.arange(strip_height)[:, None] < edges[None, :], 1.0, 0.0)
        off_step = np.abs(w - depth_step) > _STEP_TOLERANCE
        rows = np.flatnonzero(off_step.any(axis=1))
        lo, hi = int(rows[0]) - 1, int(rows[-1]) + 2
        base = int(np.floor(rest))
        band_start = lo - base
        table = np.empty((self.phases, hi - lo))
        for j in range(self.phases):
            frac = edges[j] - np.floor(edges[j])
            phase = round(frac * self.phases) % self.phases
            shift = int(np.floor(edges[j])) - base
            table[phase] = w[lo + shift: hi + shift, j]
        return table.astype(np.float32), band_start

    def _noisy_banks(self, rng: np.random.Generator,
                     size: int) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """Frames of the lit empty flask (air) and of the flask full of liquid, with noise, each
        padded with `pad` rows (copies of the edge rows) above and below."""
        spec = self.spec
        lit = dataclasses.replace(spec, dark_dn=spec.bright_dn, bright_band=None)
        dark = dataclasses.replace(lit, bright_dn=spec.dark_dn, dark_dn=spec.dark_dn)
        air = np.stack([render_frame(lit, 0.0, rng)[0] for _ in range(size)])
        liquid = np.stack([render_frame(dark, 0.0, rng)[0] for _ in range(size)])
        air[:, :, ~self._inside] = liquid[:, :, ~self._inside]  # the walls never light up
        widths = ((0, 0), (self._pad, self._pad), (0, 0))
        return np.pad(air, widths, mode="edge"), np.pad(liquid, widths, mode="edge")

    def frame(self, eta_m: float,
              rng: np.random.Generator) -> tuple[NDArray[np.uint8], GroundTruth]:
        """One Mono8 frame for wave height `eta_m` (m) and the renderer's exact ground truth."""
        truth = ground_truth(self.spec, eta_m)
        height, pad = self.spec.height_px, self._pad
        air = self._air_bank[rng.integers(len(self._air_bank))]
        liquid = self._liquid_bank[rng.integers(len(self._liquid_bank))]
        edge = truth.rows(self._columns)
        base = np.floor(edge)
        phase = np.rint((edge - base) * self.phases).astype(np.int64)
        carry = phase == self.phases
        # First band row of each column, in padded rows; off-image bands park in the padding.
        top = np.clip(base.astype(np.int64) + carry + self._band_start + pad,
                      0, height + 2 * pad - self._band_rows)
        phase[carry] = 0
        phase[~self._inside] = self.phases  # walls: weight 0, liquid everywhere
        out = liquid.copy()
        image_top = np.where(self._inside, top, 0).astype(np.int16)
        above = (self._image_rows < image_top[None, :]).view(np.uint8)
        cv2.copyTo(air[pad:pad + height], above, out[pad:pad + height])
        flat = self._band_flat + (top * self.spec.width_px)[None, :]
        a = air.ravel()[flat].astype(np.float32)
        b = liquid.ravel()[flat].astype(np.float32)
        blended = b + (a - b) * self._weights[:, phase] + 0.5
        out.ravel()[flat] = blended.astype(np.uint8)
        return out[pad:pad + height], truth
