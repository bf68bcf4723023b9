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
"""

from __future__ import annotations

import functools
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
                           seed=self.seed, rms=self.rms, correlation=self.correlation)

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
    if seed is None or params.roughness_rms == 0.0:
        heights = np.zeros((nrow, ncol))
    else:
        rng = np.random.default_rng(seed)
        field = gaussian_field(rng, (nrow, ncol), dx, params.roughness_correlation)
        x = x0 + dx * np.arange(ncol)
        s = np.clip((x - params.start_pad) / BLEND, 0.0, 1.0)
        ramp = s * s * (3 - 2 * s)  # smooth step: no kink where the pad ends
        heights = params.roughness_rms * field * ramp[None, :]
    return Heightfield(heights=heights, x0=x0, y0=y0, spacing=dx, seed=seed,
                       rms=0.0 if seed is None else params.roughness_rms,
                       correlation=params.roughness_correlation)


def save_preview(terrain: Heightfield, path: str | Path, *, path_xy: np.ndarray | None = None,
                 title: str | None = None) -> None:
    """PNG of the heightfield (top view, colour = height), optionally with the hub's path."""
    # matplotlib (~0.5 s) only for a preview: the 3D walks that build terrains never draw
    import matplotlib.pyplot as plt

    path = Path(path)
    h = terrain.heights * 1e3
    aspect = terrain.width / max(terrain.length, 1e-9)
    fig, ax = plt.subplots(figsize=(8.0, min(max(8.0 * aspect, 2.2), 9.0) + 0.6),
                           constrained_layout=True)
    lim = max(float(np.abs(h).max()), 1e-6)
    im = ax.imshow(h, origin="lower", cmap="terrain", vmin=-lim, vmax=lim, aspect="equal",
                   extent=(terrain.x0, terrain.x0 + terrain.length, terrain.y0,
                           terrain.y0 + terrain.width))
    if path_xy is not None and len(path_xy):
        ax.plot(path_xy[:, 0], path_xy[:, 1], "k-", lw=1.0, label="hub path")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("x (walking direction) [m]")
    ax.set_ylabel("y [m]")
    name = "flat" if terrain.seed is None else f"seed {terrain.seed}"
    ax.set_title(title or f"terrain {name}: RMS {terrain.rms * 1e3:.1f} mm, "
                          f"correlation {terrain.correlation:.2f} m")
    fig.colorbar(im, ax=ax, label="height [mm]", shrink=0.8)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
