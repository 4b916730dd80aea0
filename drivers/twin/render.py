"""Synthetic camera frames of the backlit flask, with the exact surface that was drawn.

The picture is the one the lab camera sees through the flask: a bright backlight above the free
surface, the liquid dark below it, and the surface a straight line tilted by the wave, blurred by
the optics. On top of that come the things that trouble a real pipeline: shot and read noise,
uneven backlight fall-off, a meniscus climbing the side walls, droplets stuck on the glass and a
bright band under the surface.

Image coordinates: x is the column (to the right), y the row (downward), pixel centres sit at
integer coordinates. The flask axis s runs along x with `axis_sign` (+1: s grows with x), and the
surface height z runs up, against y. A wave height η at the wall s = +L/2 tilts the plane to the
slope dz/ds = 2η/L (volume is kept, so the plane pivots about the tank centre); in the image that
is the row slope dy/dx = −axis_sign·2η/L (square pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


@dataclass(frozen=True)
class LightProfile:
    """Backlight brightness across the ROI: 1 at `centre`, falling off quadratically.

    `falloff` is the fractional loss at the ROI corner farthest from the centre (0.4: that corner
    gets 60 % of the light). `centre` is given as fractions of the ROI width and height; an
    off-centre peak makes the fall-off lopsided, which is what biases a global threshold.
    """

    falloff: float = 0.0
    centre: tuple[float, float] = (0.5, 0.5)

    def __post_init__(self) -> None:
        _require(0.0 <= self.falloff < 1.0, f"light.falloff must be in [0, 1), got {self.falloff}")
        _require(all(math.isfinite(c) for c in self.centre),
                 f"light.centre must be finite, got {self.centre}")

    def gain(self, width: int, height: int) -> FloatArray:
        """The relative brightness (H×W, ≤ 1) over a `width`×`height` ROI."""
        cx, cy = self.centre[0] * (width - 1), self.centre[1] * (height - 1)
        dx = np.arange(width) - cx
        dy = np.arange(height)[:, None] - cy
        r2 = dx**2 + dy**2
        corners = [(x - cx) ** 2 + (y - cy) ** 2 for x in (0, width - 1) for y in (0, height - 1)]
        return 1.0 - self.falloff * r2 / max(corners)


@dataclass(frozen=True)
class SensorNoise:
    """Photon shot noise and read noise of the sensor, in digital numbers (DN) of Mono8.

    `electrons_per_dn` is the conversion gain (e⁻/DN); a pixel of mean level μ DN then has shot
    noise √(μ/K) DN. `read_noise_dn` is the Gaussian read noise (DN rms).
    """

    electrons_per_dn: float = 40.0
    read_noise_dn: float = 0.7

    def __post_init__(self) -> None:
        _require(self.electrons_per_dn > 0, "noise.electrons_per_dn must be > 0, "
                 f"got {self.electrons_per_dn}")
        _require(self.read_noise_dn >= 0,
                 f"noise.read_noise_dn must be ≥ 0, got {self.read_noise_dn}")


@dataclass(frozen=True)
class Meniscus:
    """The liquid climbing the side walls: a rise of `height_px` at the wall decaying over
    `decay_px` (the capillary length, about 2.7 mm for water, in pixels)."""

    height_px: float = 20.0
    decay_px: float = 60.0

    def __post_init__(self) -> None:
        _require(self.height_px >= 0, f"meniscus.height_px must be ≥ 0, got {self.height_px}")
        _require(self.decay_px > 0, f"meniscus.decay_px must be > 0, got {self.decay_px}")


@dataclass(frozen=True)
class Droplets:
    """Droplets stuck on the glass above the surface: dark rings with a brighter core.

    Their layout comes from `seed`, so it stays put from frame to frame as real droplets do.
    `opacity` is the fraction of light a droplet's rim blocks; droplets keep at least
    `clearance_px` above the resting surface.
    """

    count: int = 12
    radius_px: tuple[float, float] = (3.0, 12.0)
    opacity: float = 0.6
    clearance_px: float = 25.0
    seed: int = 7

    def __post_init__(self) -> None:
        _require(self.count >= 0, f"droplets.count must be ≥ 0, got {self.count}")
        low, high = self.radius_px
        _require(0 < low <= high, f"droplets.radius_px must be 0 < min ≤ max, got {self.radius_px}")
        _require(0 <= self.opacity <= 1, f"droplets.opacity must be in [0, 1], got {self.opacity}")
        _require(self.clearance_px >= 0, "droplets.clearance_px must be ≥ 0")


@dataclass(frozen=True)
class BrightBand:
    """A bright band inside the liquid, `offset_px` below the surface (light reflected under the
    surface), Gaussian across with `width_px`, at `gain` times the backlight level."""

    offset_px: float = 14.0
    width_px: float = 3.0
    gain: float = 0.3

    def __post_init__(self) -> None:
        _require(self.width_px > 0, f"bright_band.width_px must be > 0, got {self.width_px}")
        _require(0 <= self.gain <= 1, f"bright_band.gain must be in [0, 1], got {self.gain}")


@dataclass(frozen=True)
class RenderSpec:
    """What the camera sees: ROI size, scale, flask, light, blur and the optional artefacts.

    `pixel_size_m` is the object-plane pixel size (m/px, square pixels); the flask interior of
    `tank_length_m` is centred on column `tank_centre_px` (default: the ROI centre) and columns
    outside it show the dark wall. `rest_row_px` is the surface row at the tank centre at rest.
    `bright_dn` and `dark_dn` are the mean levels (DN) of the lit air and of the liquid at full
    backlight; `blur_px` is the optics' Gaussian blur (σ, px).
    """

    width_px: int = 1920
    height_px: int = 400
    pixel_size_m: float = 0.060 / 1920
    tank_length_m: float = 0.060
    rest_row_px: float = 200.0
    axis_sign: int = 1
    tank_centre_px: float | None = None
    bright_dn: float = 200.0
    dark_dn: float = 20.0
    blur_px: float = 1.2
    light: LightProfile = field(default_factory=LightProfile)
    noise: SensorNoise | None = field(default_factory=SensorNoise)
    meniscus: Meniscus | None = None
    droplets: Droplets | None = None
    bright_band: BrightBand | None = None

    def __post_init__(self) -> None:
        _require(self.width_px > 0 and self.height_px > 0,
                 f"width_px and height_px must be > 0, got {self.width_px}×{self.height_px}")
        _require(self.pixel_size_m > 0, f"pixel_size_m must be > 0, got {self.pixel_size_m}")
        _require(self.tank_length_m > 0, f"tank_length_m must be > 0, got {self.tank_length_m}")
        _require(self.axis_sign in (1, -1), f"axis_sign must be +1 or -1, got {self.axis_sign}")
        _require(0 <= self.dark_dn <= self.bright_dn <= 255,
                 f"need 0 ≤ dark_dn ≤ bright_dn ≤ 255, got {self.dark_dn}, {self.bright_dn}")
        _require(self.blur_px >= 0, f"blur_px must be ≥ 0, got {self.blur_px}")

    @property
    def centre_column(self) -> float:
        """The column of the tank centre (the plane's pivot)."""
        return (self.width_px - 1) / 2 if self.tank_centre_px is None else self.tank_centre_px

    @property
    def wall_columns(self) -> tuple[float, float]:
        """The columns of the left and right inner walls (may lie outside the ROI)."""
        half = self.tank_length_m / (2 * self.pixel_size_m)
        return self.centre_column - half, self.centre_column + half


@dataclass(frozen=True)
class GroundTruth:
    """The plane that was drawn. `slope` is dz/ds (dimensionless) and `eta_m` = slope·L/2 at the
    wall s = +L/2; `image_slope` (rows per column) and `intercept_px` (row at column 0) give the
    line y = image_slope·x + intercept_px in ROI pixels."""

    eta_m: float
    slope: float
    theta_rad: float
    image_slope: float
    intercept_px: float
    centre_row_px: float

    def rows(self, columns: FloatArray) -> FloatArray:
        """The surface row (px) at each of `columns`."""
        return self.image_slope * np.asarray(columns, dtype=float) + self.intercept_px


def ground_truth(spec: RenderSpec, eta_m: float) -> GroundTruth:
    """The line in the image for the wave height `eta_m` (m) at s = +L/2."""
    _require(math.isfinite(eta_m), f"eta_m must be finite, got {eta_m}")
    slope = 2.0 * eta_m / spec.tank_length_m
    image_slope = -spec.axis_sign * slope
    intercept = spec.rest_row_px - image_slope * spec.centre_column
    return GroundTruth(eta_m=eta_m, slope=slope, theta_rad=math.atan(slope),
                       image_slope=image_slope, intercept_px=intercept,
                       centre_row_px=spec.rest_row_px)


def _edge_rows(spec: RenderSpec, truth: GroundTruth) -> FloatArray:
    """Where the dark liquid starts in each column: the plane, lifted by any meniscus."""
    x = np.arange(spec.width_px, dtype=float)
    rows = truth.rows(x)
    if spec.meniscus is not None:
        left, right = spec.wall_columns
        m = spec.meniscus
        rise = np.exp(-np.abs(x - left) / m.decay_px) + np.exp(-np.abs(right - x) / m.decay_px)
        rows = rows - m.height_px * rise
    return rows


def _transmission(spec: RenderSpec, truth: GroundTruth) -> FloatArray:
    """Fraction of the backlight reaching each pixel (H×W): 1 in air, dark_dn/bright_dn in
    liquid, with the blurred edge, the bright band and the walls."""
    y = np.arange(spec.height_px, dtype=float)[:, None]
    edge = _edge_rows(spec, truth)[None, :]
    m = truth.image_slope
    # Vertical edge width: the optics' blur seen along a column of a tilted edge, plus the
    # pixel's own box (the 1/12 term), so the drawn profile is symmetric about the true line.
    sigma = math.sqrt((spec.blur_px**2 + 1.0 / 12.0) * (1.0 + m * m))
    depth = y - edge
    from scipy.special import ndtr  # here: the daemon's config imports this package

    air = ndtr(-depth / sigma)
    liquid_level = spec.dark_dn / spec.bright_dn if spec.bright_dn > 0 else 0.0
    liquid = np.full_like(air, liquid_level)
    if spec.bright_band is not None:
        band = spec.bright_band
        liquid = liquid + band.gain * np.exp(-0.5 * ((depth - band.offset_px) / band.width_px) ** 2)
    transmission = air + (1.0 - air) * liquid
    left, right = spec.wall_columns
    x = np.arange(spec.width_px)
    outside = (x < left) | (x > right)
    transmission[:, outside] = liquid_level
    return transmission


def _droplet_mask(spec: RenderSpec) -> FloatArray:
    """Multiplicative transmission of the droplets (H×W), from their fixed layout."""
    mask = np.ones((spec.height_px, spec.width_px))
    drops = spec.droplets
    if drops is None or drops.count == 0:
        return mask
    layout = np.random.default_rng(drops.seed)
    top_limit = spec.rest_row_px - drops.clearance_px
    for _ in range(drops.count):
        radius = layout.uniform(*drops.radius_px)
        cx = layout.uniform(0, spec.width_px - 1)
        cy = layout.uniform(0, max(top_limit - radius, 0.0))
        x0, x1 = max(int(cx - radius - 2), 0), min(int(cx + radius + 3), spec.width_px)
        y0, y1 = max(int(cy - radius - 2), 0), min(int(cy + radius + 3), spec.height_px)
        if x0 >= x1 or y0 >= y1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        r = np.hypot(xx - cx, yy - cy)
        rim = np.clip(radius - r + 0.5, 0.0, 1.0)
        core = np.clip(0.45 * radius - r + 0.5, 0.0, 1.0)
        mask[y0:y1, x0:x1] *= 1.0 - drops.opacity * (rim - 0.7 * core)
    return mask


def render_mean(spec: RenderSpec, eta_m: float) -> tuple[FloatArray, GroundTruth]:
    """The noise-free expected image (DN, float H×W) and its ground truth."""
    truth = ground_truth(spec, eta_m)
    light = spec.bright_dn * spec.light.gain(spec.width_px, spec.height_px)
    mean = light * _transmission(spec, truth) * _droplet_mask(spec)
    return mean, truth


def render_frame(spec: RenderSpec, eta_m: float,
                 rng: np.random.Generator) -> tuple[NDArray[np.uint8], GroundTruth]:
    """One Mono8 frame (H×W uint8) for the wave height `eta_m` (m), and the exact truth.

    Shot noise is drawn as Poisson photo-electrons, read noise as Gaussian, both from `rng`;
    the result is rounded and clipped to 0…255 as the sensor's ADC does.
    """
    mean, truth = render_mean(spec, eta_m)
    if spec.noise is None:
        image = mean
    else:
        k = spec.noise.electrons_per_dn
        image = rng.poisson(mean * k) / k
        if spec.noise.read_noise_dn > 0:
            image = image + rng.normal(0.0, spec.noise.read_noise_dn, size=image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8), truth
