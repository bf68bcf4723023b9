"""Terrains of the 3D study (Section 5.1): flat ground, or a seeded random heightfield.

The paper's uneven terrains were made with a Unity terrain tool and are not published; ours are
stationary Gaussian random fields with a stated roughness, so a result can be tied to it:

    h(x, y) with E[h] = 0, E[h^2] = rms^2, E[h(p) h(p + r)] = rms^2 exp(-|r|^2 / lc^2),

made by filtering white noise in the Fourier domain with the square root of that covariance's
spectrum (a Gaussian of standard deviation sqrt(2) / lc in wavenumber) and rescaling to the exact
sample RMS.  A flat start pad (the robot's first ``start_pad`` metres) blends into the field with
a smooth step over ``BLEND`` metres, so every run starts on the same ground.

Terrain names: ``flat``; ``1``, ``2``, ``3`` (the fixed seeds 1, 2, 3 at the configured roughness,
the paper's "uneven terrain no. 1-3"); ``seed:K`` (any other seed K >= 0).

Hills (``mujoco.relief`` > 0): the paper's terrain tool was set to a maximum altitude of 0.6 m.
On top of the roughness a random terrain then carries a smooth relief (:func:`hills`): a second
Gaussian field, of correlation length ``relief_correlation`` (default 4 m, smooth for a wheel of
0.18 m legs: slopes of about 0.06 rad RMS at 0.6 m), scaled so that its highest and lowest
points over the field differ by ``relief``; the start lies level.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rimless.outputs import atomic_path
from rimless.params import MujocoParams, ParameterError

BLEND = 0.5  # [m] length of the smooth transition from the start pad into the random field
BACK = 1.0  # [m] of ground behind the start position
_NAME = re.compile(r"^(flat|1|2|3|seed:(\d+))$")


def parse_terrain(name: str) -> int | None:
    """Seed of a terrain name (None for ``flat``); a bad name raises :class:`ParameterError`."""
    m = _NAME.match(str(name).strip())
    if m is None:
        raise ParameterError(f"mujoco.terrain: {name!r} is not one of flat, 1, 2, 3 or seed:K "
                             f"(K a non-negative integer)")
    if m.group(1) == "flat":
        return None
    return int(m.group(2)) if m.group(2) is not None else int(m.group(1))


@dataclass(frozen=True, eq=False)
class Heightfield:
    """A height grid: ``heights[i, j]`` is the ground height [m] at
    ``(x0 + j * spacing, y0 + i * spacing)`` (rows along y, columns along x, MuJoCo's layout)."""

    heights: np.ndarray
    x0: float
    y0: float
    spacing: float
    seed: int | None
    rms: float
    correlation: float
    relief: float = 0.0

    @property
    def length(self) -> float:
        return (self.heights.shape[1] - 1) * self.spacing

    @property
    def width(self) -> float:
        return (self.heights.shape[0] - 1) * self.spacing

    @functools.cached_property
    def is_flat(self) -> bool:
        return not np.any(self.heights)

    def height(self, x: float, y: float) -> float:
        """Bilinear interpolation of the grid at (x, y) [m] (clamped at the border)."""
        h = self.heights
        fj = np.clip((x - self.x0) / self.spacing, 0.0, h.shape[1] - 1.000001)
        fi = np.clip((y - self.y0) / self.spacing, 0.0, h.shape[0] - 1.000001)
        j, i = int(fj), int(fi)
        a, b = fj - j, fi - i
        return float((1 - a) * (1 - b) * h[i, j] + a * (1 - b) * h[i, j + 1]
                     + (1 - a) * b * h[i + 1, j] + a * b * h[i + 1, j + 1])

    def crop(self, x_range: tuple[float, float], y_range: tuple[float, float], *,
             stride: int = 1) -> Heightfield:
        """The part of the grid covering ``x_range`` x ``y_range`` [m], every ``stride``-th
        point (a lighter copy for rendering)."""
        h = self.heights
        j0 = max(int((x_range[0] - self.x0) / self.spacing), 0)
        j1 = min(int(np.ceil((x_range[1] - self.x0) / self.spacing)) + 1, h.shape[1])
        i0 = max(int((y_range[0] - self.y0) / self.spacing), 0)
        i1 = min(int(np.ceil((y_range[1] - self.y0) / self.spacing)) + 1, h.shape[0])
        sub = h[i0:i1:stride, j0:j1:stride]
        return Heightfield(heights=sub, x0=self.x0 + j0 * self.spacing,
                           y0=self.y0 + i0 * self.spacing, spacing=self.spacing * stride,
                           seed=self.seed, rms=self.rms, correlation=self.correlation,
                           relief=self.relief)

    def crop_rows(self, n_rows: int, n_cols: int) -> Heightfield:
        """The first ``n_rows`` x ``n_cols`` grid points (same origin and spacing)."""
        return dataclasses.replace(self, heights=self.heights[:n_rows, :n_cols])

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        return (self.x0 + margin <= x <= self.x0 + self.length - margin
                and self.y0 + margin <= y <= self.y0 + self.width - margin)


def gaussian_field(rng: np.random.Generator, shape: tuple[int, int], spacing: float,
                   correlation: float) -> np.ndarray:
    """Zero-mean, unit-RMS stationary field with covariance exp(-r^2 / correlation^2).

    Parameters
    ----------
    rng : numpy Generator
    shape : (rows, cols)
    spacing : grid spacing [m]
    correlation : correlation length lc [m]
    """
    noise = rng.standard_normal(shape)
    ky = 2 * np.pi * np.fft.fftfreq(shape[0], d=spacing)
    kx = 2 * np.pi * np.fft.rfftfreq(shape[1], d=spacing)
    k2 = ky[:, None] ** 2 + kx[None, :] ** 2
    # Spectrum of exp(-r^2/lc^2) is proportional to exp(-k^2 lc^2 / 4); filter by its root.
    filt = np.exp(-k2 * correlation ** 2 / 8.0)
    field = np.fft.irfft2(np.fft.rfft2(noise) * filt, s=shape)
    field -= field.mean()
    return field / field.std()


def make_terrain(params: MujocoParams, *, length: float | None = None) -> Heightfield:
    """The terrain named by ``params.terrain`` (grid of ``params.terrain_resolution``).

    The grid spans x in [-BACK, length - BACK] and y in [-width/2, width/2]; heights are zero
    on the start pad x < ``params.start_pad`` and blend into the field over ``BLEND`` metres.
    """
    seed = parse_terrain(params.terrain)
    length = params.terrain_length if length is None else length
    dx = params.terrain_resolution
    ncol = int(round(length / dx)) + 1
    nrow = int(round(params.terrain_width / dx)) + 1
    x0, y0 = -BACK, -0.5 * (nrow - 1) * dx
    heights = np.zeros((nrow, ncol))
    x = x0 + dx * np.arange(ncol)
    if seed is not None and params.roughness_rms > 0.0:
        rng = np.random.default_rng(seed)
        field = gaussian_field(rng, (nrow, ncol), dx, params.roughness_correlation)
        heights += params.roughness_rms * field * _smooth_step(
            (x - params.start_pad) / BLEND)[None, :]
    if seed is not None and params.relief > 0.0:
        heights += hills(params, seed, (nrow, ncol), x)
    return Heightfield(heights=heights, x0=x0, y0=y0, spacing=dx, seed=seed,
                       rms=0.0 if seed is None else params.roughness_rms,
                       correlation=params.roughness_correlation,
                       relief=0.0 if seed is None else params.relief)


def _smooth_step(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3 - 2 * s)  # no kink where it starts or ends


#: The hills' stream of random numbers is the seed's, after the roughness's.
_HILLS_STREAM = 1


def hills(params: MujocoParams, seed: int, shape: tuple[int, int], x: np.ndarray
          ) -> np.ndarray:
    """The smooth relief of a random terrain: a Gaussian field of correlation length
    ``relief_correlation`` scaled so that its highest and lowest points over the field differ
    by ``relief``, shifted so that the start is at height zero; the start pad (and its blend
    over one correlation length) lies level at the start's height, so every walk starts on
    level ground."""
    dx = params.terrain_resolution
    rng = np.random.default_rng([seed, _HILLS_STREAM])
    # the field on a grid padded by two correlation lengths: the FFT's periodic wrap-around
    # does not join the far edges of the walking field
    pad = int(np.ceil(2 * params.relief_correlation / dx))
    big = gaussian_field(rng, (shape[0] + 2 * pad, shape[1] + 2 * pad), dx,
                         params.relief_correlation)[pad:pad + shape[0], pad:pad + shape[1]]
    big = params.relief * (big - big.min()) / (big.max() - big.min())
    # the start (x = 0, y = 0): the middle row, the column nearest x = 0
    h0 = float(big[shape[0] // 2, int(np.argmin(np.abs(x)))])
    ramp = _smooth_step((x - params.start_pad) / params.relief_correlation)[None, :]
    return (big - h0) * ramp


#: Colours of the hills' texture from the lowest to the highest ground (RGB, 0-1).
_PALETTE = np.array([[0.30, 0.52, 0.30], [0.62, 0.68, 0.42], [0.72, 0.62, 0.44],
                     [0.55, 0.42, 0.32]])
#: Height between two contour lines of the hills' texture [m].
CONTOUR_STEP = 0.05


def _blur(h: np.ndarray, sigma: float) -> np.ndarray:
    """A Gaussian blur of ``sigma`` grid points (separable, edges repeated)."""
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    p = np.pad(h, r, mode="edge")
    p = np.apply_along_axis(np.convolve, 1, p, k, mode="valid")
    return np.apply_along_axis(np.convolve, 0, p, k, mode="valid")


def relief_texture(terrain: Heightfield, *, upsample: int = 1) -> np.ndarray:
    """An RGB image (uint8, ``upsample`` pixels per grid spacing, rows along y as ``heights``)
    that shows the ground's relief in a render: colour by height, hill-shading from the
    north-west, a contour line every :data:`CONTOUR_STEP` and a line every metre for scale."""
    h = terrain.heights
    spacing = terrain.spacing
    if upsample > 1:  # bilinear: thinner lines, no new relief
        from scipy.ndimage import zoom

        n, m = h.shape
        h = zoom(h, ((upsample * (n - 1) + 1) / n, (upsample * (m - 1) + 1) / m), order=1)
        spacing /= upsample
    lo, span = float(h.min()), max(float(np.ptp(h)), 1e-9)
    u = (h - lo) / span * (len(_PALETTE) - 1)
    k = np.clip(u.astype(int), 0, len(_PALETTE) - 2)
    f = (u - k)[..., None]
    rgb = (1 - f) * _PALETTE[k] + f * _PALETTE[k + 1]
    gy, gx = np.gradient(h, spacing)
    n = np.stack([-gx, -gy, np.ones_like(h)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    light = np.array([-1.0, 1.0, 1.0]) / math.sqrt(3.0)  # from the north-west, 35 degrees up
    rgb *= (0.55 + 0.45 * np.clip(n @ light, 0.0, 1.0) / light[2])[..., None].clip(0, 1.25)
    level = np.floor(_blur(h, 3.0 * upsample) / CONTOUR_STEP)  # of the hills, not of the roughness
    line = np.zeros(h.shape, bool)
    line[:, 1:] |= level[:, 1:] != level[:, :-1]
    line[1:, :] |= level[1:, :] != level[:-1, :]
    rgb[line] *= 0.55
    x = terrain.x0 + spacing * np.arange(h.shape[1])
    y = terrain.y0 + spacing * np.arange(h.shape[0])
    metre = (np.abs(x - np.round(x)) < 0.5 * spacing)[None, :] | \
        (np.abs(y - np.round(y)) < 0.5 * spacing)[:, None]
    rgb[metre] *= 0.8
    return (np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)


def save_preview(terrain: Heightfield, path: str | Path, *, path_xy: np.ndarray | None = None,
                 title: str | None = None) -> None:
    """PNG of the heightfield from above: colour = height, hill-shaded (light from the
    north-west) and with contour lines, so that relief shows; optionally the hub's path."""
    # matplotlib (~0.5 s) only for a preview: the 3D walks that build terrains never draw
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource, Normalize

    path = Path(path)
    h = terrain.heights * 1e3
    aspect = terrain.width / max(terrain.length, 1e-9)
    fig, ax = plt.subplots(figsize=(8.0, min(max(8.0 * aspect, 2.2), 9.0) + 0.6),
                           constrained_layout=True)
    lim = max(float(np.abs(h).max()), 1e-6)
    extent = (terrain.x0, terrain.x0 + terrain.length, terrain.y0, terrain.y0 + terrain.width)
    cmap, norm = plt.get_cmap("terrain"), Normalize(-lim, lim)
    # heights in metres against the grid spacing in metres: true slopes for the shading
    rgb = LightSource(azdeg=315, altdeg=45).shade(
        terrain.heights, cmap=cmap, norm=Normalize(-lim / 1e3, lim / 1e3), blend_mode="soft",
        vert_exag=1.0, dx=terrain.spacing, dy=terrain.spacing)
    ax.imshow(rgb, origin="lower", aspect="equal", extent=extent)
    if not terrain.is_flat:
        xs = terrain.x0 + terrain.spacing * np.arange(h.shape[1])
        ys = terrain.y0 + terrain.spacing * np.arange(h.shape[0])
        ax.contour(xs, ys, h, levels=12, colors="k", linewidths=0.4, alpha=0.5)
    if path_xy is not None and len(path_xy):
        ax.plot(path_xy[:, 0], path_xy[:, 1], "k-", lw=1.0, label="hub path")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("x (walking direction) [m]")
    ax.set_ylabel("y [m]")
    name = "flat" if terrain.seed is None else f"seed {terrain.seed}"
    hills = f", hills {terrain.relief:.2f} m" if terrain.relief > 0 else ""
    ax.set_title(title or f"terrain {name}: RMS {terrain.rms * 1e3:.1f} mm, "
                          f"correlation {terrain.correlation:.2f} m{hills}")
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="height [mm]",
                 shrink=0.8)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
