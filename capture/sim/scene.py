"""Procedural scenes ray-cast with numpy: textured quads, axis-aligned boxes and spheres, lit
by point lights, with textured emitters. World frame: z up, metres. Radiance is linear, in
arbitrary units (a mid-grey lit surface is about 0.5; emitters reach tens)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from capture.sim.textures import noise_texture, sample

_EPS = 1e-4


@dataclass
class Material:
    texture: int  # index into Scene.textures
    scale: float = 1.0  # texture tiles per metre
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)  # RGB albedo multiplier
    emission: float = 0.0  # > 0: an emitter of radiance emission * (0.4 + texture)
    scale_v: float | None = None  # tiles per metre along the second axis (None = scale)


@dataclass
class Quad:
    centre: tuple[float, float, float]
    axis_a: tuple[float, float, float]  # unit vector
    axis_b: tuple[float, float, float]  # unit vector, orthogonal to axis_a
    half_a: float  # metres
    half_b: float
    material: Material

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Hit distance [N] (inf for a miss) of rays from origin o [3] along d [N, 3]."""
        c, a, b = (np.asarray(v, np.float64) for v in (self.centre, self.axis_a, self.axis_b))
        n = np.cross(a, b)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = float((c - o) @ n) / (d @ n)
        oc = o - c
        sa = t * (d @ a) + oc @ a
        sb = t * (d @ b) + oc @ b
        hit = (t > _EPS) & (np.abs(sa) <= self.half_a) & (np.abs(sb) <= self.half_b)
        return np.where(hit, t, np.inf)

    def surface(self, p: np.ndarray, d: np.ndarray):
        c, a, b = (np.asarray(v, np.float64) for v in (self.centre, self.axis_a, self.axis_b))
        n = np.cross(a, b)
        normal = -np.sign(d @ n)[:, None] * n[None, :]
        return normal, np.stack([(p - c) @ a, (p - c) @ b], -1)


@dataclass
class Box:
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    material: Material

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1 = (lo - o) * inv
            t2 = (hi - o) * inv
        tn = np.minimum(t1, t2)
        tf = np.maximum(t1, t2)
        tmin = np.maximum(np.maximum(tn[:, 0], tn[:, 1]), tn[:, 2])
        tmax = np.minimum(np.minimum(tf[:, 0], tf[:, 1]), tf[:, 2])
        hit = (tmax >= tmin) & (tmin > _EPS)
        return np.where(hit, tmin, np.inf)

    def surface(self, p: np.ndarray, d: np.ndarray):
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        dist = np.minimum(np.abs(p - lo), np.abs(p - hi))  # the hit face is the nearest plane
        axis = np.argmin(dist, axis=1)
        idx = np.arange(len(p))
        normal = np.zeros_like(p)
        normal[idx, axis] = -np.sign(d[idx, axis])
        other = np.array([[1, 2], [0, 2], [0, 1]])[axis]
        uv = np.stack([p[idx, other[:, 0]], p[idx, other[:, 1]]], -1) + axis[:, None] * 0.37
        return normal, uv


@dataclass
class Sphere:
    centre: tuple[float, float, float]
    radius: float
    material: Material

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        oc = o - np.asarray(self.centre)
        b = d @ oc
        cc = float(oc @ oc) - self.radius**2
        disc = b * b - cc
        t = -b - np.sqrt(np.maximum(disc, 0))
        return np.where((disc > 0) & (t > _EPS), t, np.inf)

    def surface(self, p: np.ndarray, d: np.ndarray):
        normal = (p - np.asarray(self.centre)) / self.radius
        theta = np.arctan2(normal[:, 1], normal[:, 0])
        phi = np.arccos(np.clip(normal[:, 2], -1, 1))
        uv = np.stack([theta * self.radius, phi * self.radius], -1)
        return normal, uv


@dataclass
class Scene:
    name: str
    primitives: list
    lights: list[tuple[tuple[float, float, float], float]]  # (position m, intensity)
    textures: list[np.ndarray]
    ambient: float = 0.02
    camera_centre: tuple[float, float, float] = (0.0, 0.0, 1.2)  # trajectory centre, metres
    look_at: tuple[float, float, float] = (0.0, 2.0, 0.9)
    aabb: tuple[tuple[float, float, float], tuple[float, float, float]] = field(
        default=((-2.0, -1.0, 0.0), (2.0, 3.0, 2.5))
    )
    trajectory: object = None  # optional (duration_s, seed) -> trajectory with .pose(t_s)

    def render(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays from one origin ``o`` [3] along unit directions ``d`` [N, 3] (world frame) ->
        linear RGB radiance [N, 3] float32 and hit distance [N] (inf for a miss)."""
        o = np.asarray(o, np.float64)
        n = len(d)
        ts = np.stack([prim.intersect(o, d) for prim in self.primitives])  # [P, N]
        which = np.argmin(ts, axis=0)
        best = ts[which, np.arange(n)]
        out = np.zeros((n, 3), np.float32)
        for k, prim in enumerate(self.primitives):
            sel = np.nonzero((which == k) & np.isfinite(best))[0]
            if len(sel) == 0:
                continue
            p = o + best[sel, None] * d[sel]
            normal, uv = prim.surface(p, d[sel])
            out[sel] = self._shade(prim.material, p, normal, uv)
        return out, best

    def _shade(self, m: Material, p: np.ndarray, normal: np.ndarray, uv: np.ndarray):
        sv = m.scale if m.scale_v is None else m.scale_v
        tex = sample(self.textures[m.texture], uv[:, 0] * m.scale + 0.5, uv[:, 1] * sv + 0.5)
        tint = np.asarray(m.tint, np.float32)
        if m.emission > 0:
            return (m.emission * (0.4 + tex) * tint).astype(np.float32)
        irr = np.full(len(p), self.ambient)
        for pos, power in self.lights:
            lv = np.asarray(pos) - p
            dist2 = np.sum(lv * lv, axis=1)
            cos = np.sum(normal * lv, axis=1) / np.sqrt(dist2)
            irr = irr + power * np.maximum(cos, 0) / dist2
        return (tex * tint * irr[:, None].astype(np.float32)).astype(np.float32)


def _room(mat) -> list:
    x, y, z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    return [
        Quad((0, 1.0, 0.0), x, y, 2.5, 2.5, mat((0.55, 0.5, 0.45), 5.0)),  # floor
        Quad((0, 1.0, 2.6), x, y, 2.5, 2.5, mat((0.5, 0.5, 0.5), 5.0)),  # ceiling
        Quad((0, 3.2, 1.3), x, z, 2.5, 1.3, mat((0.7, 0.68, 0.6), 5.0)),  # back wall
        Quad((-2.2, 1.0, 1.3), y, z, 2.5, 1.3, mat((0.45, 0.5, 0.6), 5.0)),
        Quad((2.2, 1.0, 1.3), y, z, 2.5, 1.3, mat((0.6, 0.55, 0.5), 5.0)),
        Quad((0, -1.4, 1.3), x, z, 2.5, 1.3, mat((0.45, 0.5, 0.6), 5.0)),
    ]


def build_scene(name: str = "desk", seed: int = 0) -> Scene:
    """A built-in scene by name: "desk" (default), "studio" or "gallery". Every surface has its own
    texture, one tile over the whole surface, so nothing repeats (repetition confuses SfM)."""
    rng = np.random.default_rng(1000 + seed)
    textures: list[np.ndarray] = []

    def mat(tint, size_m: float, emission: float = 0.0) -> Material:
        textures.append(noise_texture(rng, size=512, octaves=6))
        return Material(len(textures) - 1, 1.0 / size_m, tint, emission)

    x, z = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    if name == "desk":
        prims = _room(mat) + [
            Box((-1.1, 1.4, 0.0), (1.1, 2.4, 0.72), mat((0.6, 0.4, 0.25), 2.5)),
            Box((-0.75, 1.6, 0.72), (-0.3, 2.0, 1.05), mat((0.3, 0.55, 0.85), 1.0)),
            Sphere((0.35, 1.8, 0.94), 0.22, mat((0.9, 0.35, 0.3), 1.4)),
            Box((0.7, 1.95, 0.72), (0.95, 2.2, 1.25), mat((0.85, 0.85, 0.8), 1.0)),
            # a bright textured window / lamp panel: the over-exposed region
            Quad((0.55, 3.19, 1.55), x, z, 0.55, 0.4, mat((1.0, 0.95, 0.85), 1.1, 22.0)),
        ]
        lights = [((0.5, 2.6, 1.9), 1.6), ((-1.0, 0.0, 2.3), 0.5)]
        return Scene(name, prims, lights, textures)
    if name == "studio":
        prims = _room(mat) + [
            Sphere((-0.6, 1.9, 0.45), 0.45, mat((0.8, 0.8, 0.75), 2.9)),
            Sphere((0.55, 1.5, 0.3), 0.3, mat((0.3, 0.7, 0.4), 1.9)),
            Box((0.2, 2.2, 0.0), (1.2, 2.8, 0.9), mat((0.7, 0.45, 0.7), 1.2)),
            Quad((-1.0, 3.19, 1.7), x, z, 0.45, 0.35, mat((0.9, 0.95, 1.0), 0.9, 30.0)),
            Quad((1.2, 3.19, 1.5), x, z, 0.3, 0.5, mat((1.0, 0.85, 0.7), 1.0, 15.0)),
        ]
        lights = [((-0.8, 2.6, 2.0), 1.4), ((1.0, 2.5, 1.6), 0.8)]
        return Scene(name, prims, lights, textures, look_at=(0.0, 2.0, 0.8))
    if name == "gallery":
        # held out: no default was measured on it (bench/suite.py --scenes gallery); unlike
        # desk and studio, a dark partition and a near-black sphere, an emitting globe in the
        # room, and a lit hotspot on the back wall that saturates without being an emitter
        prims = _room(mat) + [
            Box((-1.6, 2.3, 0.0), (-0.9, 2.45, 1.9), mat((0.12, 0.12, 0.14), 0.8)),
            Box((-0.35, 1.7, 0.0), (0.05, 2.1, 0.6), mat((0.75, 0.72, 0.65), 1.5)),
            Sphere((-0.15, 1.9, 0.78), 0.18, mat((0.08, 0.08, 0.1), 0.7)),
            Box((0.55, 2.0, 0.0), (0.9, 2.35, 0.9), mat((0.5, 0.6, 0.75), 1.2)),
            Sphere((0.72, 2.17, 1.03), 0.13, mat((0.95, 0.9, 0.55), 0.6)),
            Box((1.35, 2.5, 0.0), (1.5, 2.65, 2.6), mat((0.8, 0.45, 0.3), 0.7)),
            Sphere((1.0, 2.6, 1.85), 0.1, mat((1.0, 0.9, 0.75), 0.4, 30.0)),
        ]
        lights = [((0.3, 2.9, 1.4), 2.2), ((-1.5, 0.5, 2.2), 0.4)]
        return Scene(
            name, prims, lights, textures, camera_centre=(-0.1, 0.0, 1.25), look_at=(0.1, 2.0, 0.9)
        )
    raise ValueError(f"unknown scene {name!r}; built-in scenes: {', '.join(BUILT_IN)}")


SCENES = ("desk", "studio")  # the scenes the defaults were measured on (bench/suite.py)
HELD_OUT = ("gallery",)  # never used to choose a default: a check that they carry over
BUILT_IN = (*SCENES, *HELD_OUT, "calibration-board")
