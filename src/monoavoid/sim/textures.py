"""Procedural textures for the street scene, generated once with a fixed generator and encoded as PNG.

The pictures are part of the model (the same for every episode); what varies per episode is which material
each house, car and road uses and how it is tinted and lit (see `scene.SceneRandomiser`).
"""

from __future__ import annotations

import functools
import io

import numpy as np

TEXTURE_SEED = 20191107  # fixed: textures are an asset, not an episode draw


def _png(image: np.ndarray) -> bytes:
    import imageio.v3 as iio

    buffer = io.BytesIO()
    iio.imwrite(buffer, np.ascontiguousarray(image, dtype=np.uint8), extension=".png")
    return buffer.getvalue()


def _noise(rng: np.random.Generator, size: int, scale: float, octaves: int = 3) -> np.ndarray:
    """Smooth-ish value noise in [-1, 1], shape (size, size)."""
    out = np.zeros((size, size))
    for octave in range(octaves):
        cells = 4 * 2**octave
        coarse = rng.uniform(-1, 1, (cells + 1, cells + 1))
        idx = np.linspace(0, cells, size, endpoint=False)
        i0 = idx.astype(int)
        t = idx - i0
        rows = coarse[i0] * (1 - t)[:, None] + coarse[i0 + 1] * t[:, None]
        out += (rows[:, i0] * (1 - t) + rows[:, i0 + 1] * t) / 2**octave
    out += rng.uniform(-1, 1, (size, size)) * 0.35  # grain
    return np.clip(out / 1.5, -1, 1) * scale


def _colour(base: tuple[int, int, int], shade: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(base, float)[None, None, :] * (1 + shade[..., None]), 0, 255)


def asphalt(rng: np.random.Generator, base: tuple[int, int, int], size: int = 256) -> np.ndarray:
    """One 12 m x 12 m road tile: asphalt, a dashed centre line and two solid edge lines.

    Image rows run across the road (v = y), columns along it (u = x).
    """
    img = _colour(base, _noise(rng, size, 0.25))
    px_per_m = size / 12.0
    centre = size // 2
    half_line = max(1, int(0.06 * px_per_m))
    dash = int(3 * px_per_m)
    for start in range(0, size, 2 * dash):
        img[centre - half_line : centre + half_line, start : start + dash] = (225, 215, 170)
    for edge_m in (0.4, 11.6):
        row = int(edge_m * px_per_m)
        img[row - half_line : row + half_line, :] = (230, 230, 230)
    return img


def tiles(rng: np.random.Generator, base: tuple[int, int, int], size: int = 128, joints: int = 4) -> np.ndarray:
    img = _colour(base, _noise(rng, size, 0.12))
    step = size // joints
    img[::step, :] *= 0.7
    img[:, ::step] *= 0.7
    return img


def grass(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    return _colour((70, 120, 50), _noise(rng, size, 0.35, octaves=4))


def facade(rng: np.random.Generator, wall: tuple[int, int, int], style: str, size: int = 256) -> np.ndarray:
    """A two-storey house front with windows and a door; `style` picks brick, siding or stucco."""
    img = _colour(wall, _noise(rng, size, 0.12))
    if style == "brick":
        for row in range(0, size, 8):
            img[row, :] *= 0.75
            offset = 0 if (row // 8) % 2 else 8
            img[row : row + 8, offset::16] *= 0.8
    elif style == "siding":
        img[::6, :] *= 0.8
    glass = np.array((60, 80, 100), float)
    frame = np.array((235, 235, 230), float)
    for storey in range(2):
        top = 30 + storey * 110
        for left in (28, 108, 188):
            if storey == 1 and left == 108:
                img[top + 20 : top + 110, left + 5 : left + 35] = (90, 55, 40)  # door
                continue
            img[top - 3 : top + 63, left - 3 : left + 43] = frame
            img[top : top + 60, left : left + 40] = glass * (1 + rng.uniform(-0.15, 0.15))
            img[top + 28 : top + 32, left : left + 40] = frame
    return img


def foliage(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    return _colour((60, 110, 45), _noise(rng, size, 0.5, octaves=4))


def bark(rng: np.random.Generator, size: int = 64) -> np.ndarray:
    img = _colour((95, 70, 50), _noise(rng, size, 0.3))
    img[:, ::5] *= 0.7
    return img


FACADE_STYLES = (
    ("brick", (150, 70, 55)),
    ("siding", (225, 225, 215)),
    ("stucco", (215, 190, 150)),
    ("siding", (140, 165, 180)),
    ("brick", (120, 100, 90)),
)
ROAD_SHADES = ((75, 75, 78), (105, 103, 100))


@functools.lru_cache(maxsize=1)
def build_texture_assets() -> dict[str, bytes]:
    """All scene textures as {file name: PNG bytes}, for `MjModel.from_xml_string(..., assets=...)`."""
    rng = np.random.default_rng(TEXTURE_SEED)
    assets: dict[str, bytes] = {}
    for i, shade in enumerate(ROAD_SHADES):
        assets[f"road{i}.png"] = _png(asphalt(rng, shade))
    assets["sidewalk.png"] = _png(tiles(rng, (185, 182, 175)))
    assets["grass.png"] = _png(grass(rng))
    for i, (style, wall) in enumerate(FACADE_STYLES):
        assets[f"facade{i}.png"] = _png(facade(rng, wall, style))
    assets["roof.png"] = _png(tiles(rng, (90, 60, 55), joints=16))
    assets["foliage.png"] = _png(foliage(rng))
    assets["bark.png"] = _png(bark(rng))
    return assets
