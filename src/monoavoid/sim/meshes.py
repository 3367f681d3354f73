"""Low-poly triangle meshes for merged scenery (pure numpy) and their MJCF text.

Why: on Mesa's llvmpipe each drawn geom costs ~40 us whatever its size (measured: 200 small boxes add ~8 ms
to a 256x144 frame), so the street is drawn as a few dozen merged meshes instead of ~200 primitives.
Vertices are duplicated per face so that faces shade flat, and every face winds counter-clockwise seen from
outside (MuJoCo culls back faces).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Mesh:
    """Triangles with per-vertex texture coordinates; `add_*` append in place."""

    vertices: list[np.ndarray] = field(default_factory=list)
    faces: list[np.ndarray] = field(default_factory=list)
    texcoords: list[np.ndarray] = field(default_factory=list)
    count: int = 0

    def add_quad(self, corners: np.ndarray, uv: np.ndarray | None = None) -> None:
        """Quad (4, 3), counter-clockwise seen from the side it faces."""
        if uv is None:
            uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        self.vertices.append(np.asarray(corners, float))
        self.texcoords.append(np.asarray(uv, float))
        n = self.count
        self.faces.append(np.array([[n, n + 1, n + 2], [n, n + 2, n + 3]]))
        self.count += 4

    def add_triangle(self, corners: np.ndarray, uv: np.ndarray | None = None) -> None:
        if uv is None:
            uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]])
        self.vertices.append(np.asarray(corners, float))
        self.texcoords.append(np.asarray(uv, float))
        n = self.count
        self.faces.append(np.array([[n, n + 1, n + 2]]))
        self.count += 3

    def add_box(self, centre, half, yaw_rad: float = 0.0, uv_scale: tuple[float, float] = (1.0, 1.0),
                top: bool = True, bottom: bool = False) -> None:
        """Axis-aligned (then yawed) box; side faces get u across the face (uv_scale[0] repeats per face
        width in metres, 0 = once) and v up (uv_scale[1] repeats over the height, 0 = once)."""
        cx, cy, cz = centre
        hx, hy, hz = half
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)

        def world(p: np.ndarray) -> np.ndarray:
            return np.column_stack([cx + c * p[:, 0] - s * p[:, 1], cy + s * p[:, 0] + c * p[:, 1], cz + p[:, 2]])

        def side_uv(width: float, height: float) -> np.ndarray:
            u = uv_scale[0] * width if uv_scale[0] > 0 else 1.0
            v = uv_scale[1] * height if uv_scale[1] > 0 else 1.0
            return np.array([[0, 0], [u, 0], [u, v], [0, v]], float)

        # Each side: corners counter-clockwise seen from outside, starting bottom-left.
        sides = [
            (np.array([[hx, -hy, -hz], [hx, hy, -hz], [hx, hy, hz], [hx, -hy, hz]]), 2 * hy),  # +x
            (np.array([[-hx, hy, -hz], [-hx, -hy, -hz], [-hx, -hy, hz], [-hx, hy, hz]]), 2 * hy),  # -x
            (np.array([[hx, hy, -hz], [-hx, hy, -hz], [-hx, hy, hz], [hx, hy, hz]]), 2 * hx),  # +y
            (np.array([[-hx, -hy, -hz], [hx, -hy, -hz], [hx, -hy, hz], [-hx, -hy, hz]]), 2 * hx),  # -y
        ]
        for corners, width in sides:
            self.add_quad(world(corners.astype(float)), side_uv(width, 2 * hz))
        if top:
            self.add_quad(world(np.array([[-hx, -hy, hz], [hx, -hy, hz], [hx, hy, hz], [-hx, hy, hz]], float)))
        if bottom:
            self.add_quad(world(np.array([[-hx, hy, -hz], [hx, hy, -hz], [hx, -hy, -hz], [-hx, -hy, -hz]], float)))

    def add_gable_roof(self, centre, half_x: float, half_y: float, height: float) -> None:
        """A ridge along x over a rectangle at z = centre[2]."""
        cx, cy, z = centre
        x0, x1, y0, y1, zt = cx - half_x, cx + half_x, cy - half_y, cy + half_y, z + height
        self.add_quad(np.array([[x0, y0, z], [x1, y0, z], [x1, cy, zt], [x0, cy, zt]]),
                      np.array([[0, 0], [half_x, 0], [half_x, 2], [0, 2]], float))
        self.add_quad(np.array([[x1, y1, z], [x0, y1, z], [x0, cy, zt], [x1, cy, zt]]),
                      np.array([[0, 0], [half_x, 0], [half_x, 2], [0, 2]], float))
        self.add_triangle(np.array([[x1, y0, z], [x1, y1, z], [x1, cy, zt]]))
        self.add_triangle(np.array([[x0, y1, z], [x0, y0, z], [x0, cy, zt]]))

    def add_cylinder(self, centre, radius: float, half_length: float, axis: str = "z", sides: int = 8) -> None:
        """A prism approximating a cylinder along the x, y or z axis (caps included)."""
        angles = np.linspace(0, 2 * math.pi, sides + 1)
        ring = np.column_stack([np.cos(angles), np.sin(angles)]) * radius

        def place(a: np.ndarray, h: float) -> np.ndarray:
            # (a0, a1) in the plane across the axis, h along it; right-handed for each axis.
            if axis == "z":
                p = np.column_stack([a[:, 0], a[:, 1], np.full(len(a), h)])
            elif axis == "y":
                p = np.column_stack([a[:, 1], np.full(len(a), h), a[:, 0]])
            else:
                p = np.column_stack([np.full(len(a), h), a[:, 0], a[:, 1]])
            return p + np.asarray(centre, float)

        for i in range(sides):
            seg = ring[i : i + 2]
            bottom, topr = place(seg, -half_length), place(seg, half_length)
            self.add_quad(np.array([bottom[0], bottom[1], topr[1], topr[0]]),
                          np.array([[i / sides, 0], [(i + 1) / sides, 0], [(i + 1) / sides, 1], [i / sides, 1]]))
            centre_top = place(np.zeros((1, 2)), half_length)[0]
            centre_bottom = place(np.zeros((1, 2)), -half_length)[0]
            self.add_triangle(np.array([topr[0], topr[1], centre_top]))
            self.add_triangle(np.array([bottom[1], bottom[0], centre_bottom]))

    def add_ellipsoid(self, centre, radii, slices: int = 8, stacks: int = 5) -> None:
        """A UV-sphere ellipsoid (quads, with degenerate quads at the poles)."""
        phi = np.linspace(-math.pi / 2, math.pi / 2, stacks + 1)
        theta = np.linspace(0, 2 * math.pi, slices + 1)
        radii = np.asarray(radii, float)

        def point(p: float, t: float) -> np.ndarray:
            return np.asarray(centre, float) + radii * np.array([math.cos(p) * math.cos(t), math.cos(p) * math.sin(t),
                                                                 math.sin(p)])

        for i in range(stacks):
            for j in range(slices):
                quad = np.array([point(phi[i], theta[j]), point(phi[i], theta[j + 1]),
                                 point(phi[i + 1], theta[j + 1]), point(phi[i + 1], theta[j])])
                uv = (np.array([[j, i], [j + 1, i], [j + 1, i + 1], [j, i + 1]], float)
                      / np.array([slices / 3, stacks / 2]))
                self.add_quad(quad, uv)

    def mjcf(self, name: str) -> str:
        """`<mesh>` element text; an empty mesh gets one invisible tiny triangle (MuJoCo rejects empty meshes)."""
        if not self.count:
            self.add_triangle(np.array([[0, 0, -50.0], [0.01, 0, -50.0], [0, 0.01, -50.0]]))
        vertices = np.concatenate(self.vertices)
        faces = np.concatenate(self.faces)
        uv = np.concatenate(self.texcoords)
        fmt = lambda a: " ".join(f"{v:.4g}" for v in a.reshape(-1))  # noqa: E731
        return (f'<mesh name="{name}" vertex="{fmt(vertices)}" face="{" ".join(map(str, faces.reshape(-1)))}" '
                f'texcoord="{fmt(uv)}" inertia="shell"/>')
