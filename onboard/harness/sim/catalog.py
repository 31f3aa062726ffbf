"""Object classes of the simulated dives: geometry (analytic primitives), appearance, acoustics.

Each class is a union of primitives in the object's frame: origin on the floor under the object
centre, x along the object's long axis (its yaw), y to starboard of it, z down (NED), so "up"
is negative z. The paper's objects: round and star-shaped lobster cages, green and blue seaweed
patches, tires, a small hand net, two kinds of towfish, pipes on anchors; Run 1 adds a large hand
net, pool stairs, recycling bins, trash bins and canoe paddles, Run 2 a model submarine and a plain
pipe; Run 5 adds a fish cage, a ladder, a pipe, a T-slot aluminium structure and algae markings on
the tank wall (distractors the map score excludes). Tires and round lobster cages look alike on
purpose (dark, round, the same size), so do the two hand nets (one shape, two sizes), and the white
PVC pipe has little contrast on light tiles. Sizes are those of the real objects: a 0.4 m and a
0.6 m landing-net hoop, 3-step pool stairs 0.75 x 0.6 x 0.48 m, a 60 l curbside recycling box,
a 90 l round trash can, a 1.36 m canoe paddle, a 1.3 m model submarine.

Class ids are stable: the position in :data:`CLASSES`.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from onboard.harness.sim.geometry import Material
from onboard.harness.sim.textures import object_texture
from onboard.frames import rot_x, rot_y, rot_z


@dataclass(frozen=True)
class PrimSpec:
    kind: str
    size: tuple[float, float, float]
    R: np.ndarray  # object_R_primitive
    t: tuple[float, float, float]  # primitive origin in the object frame
    material: str


@dataclass(frozen=True)
class ObjectClass:
    name: str
    class_id: int
    size: tuple[float, float, float]  # nominal extent (along x, along y, height), metres
    compact: bool  # the projected centre lies on the object (not a frame or a ladder)
    build: Callable[[float, float], list[PrimSpec]]  # (scale, pool depth) -> primitives
    # height of the ground-truth centre above the floor, m, from (scale, pool depth); None = half the height
    # (an object on the floor). Wall markings sit higher up the wall.
    centre_height: Callable[[float, float], float] | None = None


# name -> (reflectivity, mesh cell, mesh wire)
_MATERIALS: dict[str, tuple[float, float, float]] = {
    "rubber": (0.55, 0.0, 0.0),
    "wire_dark": (0.45, 0.05, 0.006),
    "wire_yellow": (0.45, 0.045, 0.006),
    "ring_black": (0.7, 0.0, 0.0),
    "seaweed_green": (0.12, 0.0, 0.0),
    "seaweed_blue": (0.12, 0.0, 0.0),
    "yellow_paint": (0.9, 0.0, 0.0),
    "orange_paint": (0.9, 0.0, 0.0),
    "pvc_white": (0.45, 0.0, 0.0),
    "pvc_grey": (0.5, 0.0, 0.0),
    "concrete_block": (0.7, 0.0, 0.0),
    "aluminium": (0.8, 0.0, 0.0),
    "steel": (0.85, 0.0, 0.0),
    "net_black": (0.15, 0.045, 0.004),
    "net_blue": (0.1, 0.025, 0.0025),
    "frame_grey": (0.7, 0.0, 0.0),
    "handle_black": (0.5, 0.0, 0.0),
    "net_green": (0.12, 0.03, 0.003),
    "step_white": (0.5, 0.0, 0.0),
    "hdpe_blue": (0.55, 0.0, 0.0),
    "bin_grey": (0.55, 0.0, 0.0),
    "bin_inside": (0.3, 0.0, 0.0),
    "paddle_red": (0.5, 0.0, 0.0),
    "sub_grey": (0.8, 0.0, 0.0),
    "sub_black": (0.8, 0.0, 0.0),
    "algae_wall": (0.05, 0.0, 0.0),
}


@cache
def material(name: str) -> Material:
    refl, cell, wire = _MATERIALS[name]
    tex, texel = object_texture(name)
    return Material(name=name, texture=tex, texel_m=texel, reflectivity=refl, mesh_cell_m=cell, mesh_wire_m=wire)


I3 = np.eye(3)
ALONG_X = rot_y(math.pi / 2)  # primitive z axis -> object x
ALONG_Y = rot_x(-math.pi / 2)  # primitive z axis -> object y


def _rng(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode()))


def _round_cage(s: float, _d: float) -> list[PrimSpec]:
    r, h = 0.32 * s, 0.17 * s
    return [
        PrimSpec("cylinder", (r, r, h), I3, (0, 0, -h), "wire_dark"),
        PrimSpec("cylinder", (0.12 * s, 0.12 * s, 0.6 * h), I3, (0, 0, -h), "wire_dark"),  # funnel
        PrimSpec("annulus", (r + 0.012, r - 0.012, 0.012 * s), I3, (0, 0, -2 * h + 0.012 * s), "ring_black"),
        PrimSpec("annulus", (r + 0.012, r - 0.012, 0.012 * s), I3, (0, 0, -0.012 * s), "ring_black"),
    ]


def _star_cage(s: float, _d: float) -> list[PrimSpec]:
    h = 0.15 * s
    prims = [PrimSpec("cylinder", (0.17 * s, 0.17 * s, h), I3, (0, 0, -h), "wire_yellow")]
    for k in range(5):
        a = 2 * math.pi * k / 5
        R = rot_z(a)
        c = 0.27 * s
        prims.append(
            PrimSpec(
                "box", (0.17 * s, 0.065 * s, h * 0.8), R, (c * math.cos(a), c * math.sin(a), -h * 0.8), "wire_yellow"
            )
        )
    prims.append(PrimSpec("annulus", (0.19 * s, 0.165 * s, 0.012 * s), I3, (0, 0, -2 * h), "ring_black"))
    return prims


def _seaweed(name: str, blade_w: float, n: int) -> Callable[[float, float], list[PrimSpec]]:
    def build(s: float, _d: float) -> list[PrimSpec]:
        rng = _rng(name)
        prims = [PrimSpec("ellipsoid", (0.24 * s, 0.2 * s, 0.05 * s), I3, (0, 0, 0), name)]
        for k in range(n):
            a = 2 * math.pi * k / n + rng.uniform(-0.3, 0.3)
            rad = rng.uniform(0.04, 0.2) * s
            hgt = rng.uniform(0.16, 0.26) * s
            lean = rng.uniform(0.15, 0.5)
            R = rot_z(a) @ rot_y(-lean)
            centre = np.array([rad * math.cos(a), rad * math.sin(a), 0.0]) + R @ np.array([0, 0, -hgt])
            prims.append(PrimSpec("ellipsoid", (blade_w * s, 0.014 * s, hgt), R, tuple(centre), name))
        return prims

    return build


def _tire(s: float, _d: float) -> list[PrimSpec]:
    return [PrimSpec("annulus", (0.33 * s, 0.18 * s, 0.10 * s), I3, (0, 0, -0.10 * s), "rubber")]


def _hand_net(s: float, _d: float) -> list[PrimSpec]:
    return [
        PrimSpec("annulus", (0.2 * s, 0.185 * s, 0.01 * s), I3, (0, 0, -0.02 * s), "aluminium"),
        PrimSpec("ellipsoid", (0.19 * s, 0.19 * s, 0.09 * s), I3, (0, 0, -0.02 * s), "net_blue"),
        PrimSpec("cylinder", (0.016 * s, 0.016 * s, 0.3 * s), ALONG_X, (0.5 * s, 0, -0.018 * s), "handle_black"),
    ]


def _towfish_a(s: float, _d: float) -> list[PrimSpec]:
    r = 0.09 * s
    prims = [
        PrimSpec("cylinder", (r, r, 0.36 * s), ALONG_X, (0, 0, -r), "yellow_paint"),
        PrimSpec("ellipsoid", (0.16 * s, r, r), I3, (0.36 * s, 0, -r), "yellow_paint"),
        PrimSpec("ellipsoid", (0.12 * s, r, r), I3, (-0.36 * s, 0, -r), "handle_black"),
    ]
    for a in (0.0, math.pi / 2):
        R = rot_x(a + math.pi / 4)
        prims.append(PrimSpec("box", (0.07 * s, 0.004 * s, 0.17 * s), R, (-0.4 * s, 0, -r), "yellow_paint"))
    return prims


def _towfish_b(s: float, _d: float) -> list[PrimSpec]:
    r = 0.12 * s
    return [
        PrimSpec("cylinder", (r, r, 0.28 * s), ALONG_X, (0, 0, -r), "orange_paint"),
        PrimSpec("ellipsoid", (r, r, r), I3, (0.28 * s, 0, -r), "orange_paint"),
        PrimSpec("ellipsoid", (0.2 * s, r * 0.95, r * 0.95), I3, (-0.28 * s, 0, -r), "orange_paint"),
        PrimSpec("annulus", (0.17 * s, 0.15 * s, 0.05 * s), ALONG_X, (-0.42 * s, 0, -r), "steel"),
        PrimSpec("box", (0.1 * s, 0.01 * s, 0.07 * s), I3, (-0.05 * s, 0, -2 * r - 0.06 * s), "steel"),
    ]


def _pipe_anchor(s: float, _d: float) -> list[PrimSpec]:
    r = 0.055 * s
    return [
        PrimSpec("cylinder", (r, r, 0.9 * s), ALONG_X, (0, 0, -0.16 * s - r), "pvc_white"),
        PrimSpec("box", (0.1 * s, 0.19 * s, 0.08 * s), I3, (0.65 * s, 0, -0.08 * s), "concrete_block"),
        PrimSpec("box", (0.1 * s, 0.19 * s, 0.08 * s), I3, (-0.65 * s, 0, -0.08 * s), "concrete_block"),
    ]


def _fish_cage(s: float, _d: float) -> list[PrimSpec]:
    a, h = 0.6 * s, 0.5 * s
    prims = [PrimSpec("box", (a, a, h), I3, (0, 0, -h), "net_black")]
    for sx in (-1, 1):
        for sy in (-1, 1):
            prims.append(PrimSpec("cylinder", (0.025 * s, 0.025 * s, h), I3, (sx * a, sy * a, -h), "frame_grey"))
    for sy in (-1, 1):
        prims.append(PrimSpec("box", (a, 0.02 * s, 0.02 * s), I3, (0, sy * a, -2 * h), "frame_grey"))
        prims.append(PrimSpec("box", (0.02 * s, a, 0.02 * s), I3, (sy * a, 0, -2 * h), "frame_grey"))
    return prims


def _ladder(s: float, depth: float) -> list[PrimSpec]:
    half = 0.5 * depth
    prims = []
    for sy in (-1, 1):
        prims.append(PrimSpec("cylinder", (0.025, 0.025, half), I3, (0, sy * 0.27 * s, -half), "steel"))
    n = max(2, int(depth / 0.3))
    for k in range(1, n):
        z = -k * depth / n
        prims.append(PrimSpec("cylinder", (0.02, 0.02, 0.27 * s), ALONG_Y, (0, 0, z), "steel"))
    return prims


def _pipe(s: float, _d: float) -> list[PrimSpec]:
    r = 0.08 * s
    return [
        PrimSpec("cylinder", (r, r, 1.0 * s), ALONG_X, (0, 0, -r), "pvc_grey"),
        PrimSpec("cylinder", (r * 1.25, r * 1.25, 0.05 * s), ALONG_X, (0.55 * s, 0, -r), "pvc_white"),
    ]


def _t_slot(s: float, _d: float) -> list[PrimSpec]:
    b = 0.02 * s
    hgt = 0.7 * s
    prims = []
    for sy in (-1, 1):
        prims.append(PrimSpec("box", (0.5 * s, b, b), I3, (0, sy * 0.3 * s, -b), "aluminium"))
    for sx in (-1, 1):
        prims.append(PrimSpec("box", (b, 0.3 * s, b), I3, (sx * 0.5 * s, 0, -b), "aluminium"))
    prims.append(PrimSpec("box", (b, 0.3 * s, b), I3, (0, 0, -b), "aluminium"))
    prims.append(PrimSpec("box", (b, b, hgt / 2), I3, (0, 0, -hgt / 2 - 2 * b), "aluminium"))
    prims.append(PrimSpec("box", (b, 0.35 * s, b), I3, (0, 0, -hgt - 2 * b), "aluminium"))
    prims.append(PrimSpec("box", (0.06 * s, 0.06 * s, 0.03 * s), I3, (0, 0, -2 * b - 0.03 * s), "frame_grey"))
    return prims


def _large_hand_net(s: float, _d: float) -> list[PrimSpec]:
    """A landing net with a 0.6 m hoop and a 1.1 m handle (the small one: 0.4 m, 0.6 m)."""
    return [
        PrimSpec("annulus", (0.3 * s, 0.283 * s, 0.012 * s), I3, (0, 0, -0.024 * s), "aluminium"),
        PrimSpec("ellipsoid", (0.285 * s, 0.285 * s, 0.14 * s), I3, (0, 0, -0.024 * s), "net_green"),
        PrimSpec("cylinder", (0.02 * s, 0.02 * s, 0.55 * s), ALONG_X, (0.85 * s, 0, -0.022 * s), "handle_black"),
    ]


def _stairs(s: float, _d: float) -> list[PrimSpec]:
    """Free-standing 3-step pool stairs: steps 0.25 m deep, 0.16 m rise, 0.6 m wide, and two handrail posts."""
    prims = []
    for k in range(3):
        half_x = (0.75 - 0.25 * k) / 2 * s
        prims.append(
            PrimSpec("box", (half_x, 0.3 * s, 0.08 * s), I3, (0.125 * k * s, 0, -(0.16 * k + 0.08) * s), "step_white")
        )
    for sy in (-1, 1):
        prims.append(
            PrimSpec("cylinder", (0.02 * s, 0.02 * s, 0.3 * s), I3, (0.3 * s, sy * 0.32 * s, -0.3 * s), "steel")
        )
    return prims


def _recycling_bin(s: float, _d: float) -> list[PrimSpec]:
    """A blue 60 l curbside recycling box, open at the top (the dark inside shows from above)."""
    return [
        PrimSpec("box", (0.25 * s, 0.19 * s, 0.185 * s), I3, (0, 0, -0.185 * s), "hdpe_blue"),
        PrimSpec("box", (0.262 * s, 0.202 * s, 0.012 * s), I3, (0, 0, -0.37 * s), "hdpe_blue"),
        PrimSpec("box", (0.235 * s, 0.175 * s, 0.004 * s), I3, (0, 0, -0.384 * s), "bin_inside"),
    ]


def _trash_bin(s: float, _d: float) -> list[PrimSpec]:
    """A round grey 90 l trash can with a black rim, standing, open at the top."""
    return [
        PrimSpec("cylinder", (0.22 * s, 0.22 * s, 0.3 * s), I3, (0, 0, -0.3 * s), "bin_grey"),
        PrimSpec("annulus", (0.235 * s, 0.2 * s, 0.015 * s), I3, (0, 0, -0.6 * s), "handle_black"),
        PrimSpec("cylinder", (0.205 * s, 0.205 * s, 0.004 * s), I3, (0, 0, -0.604 * s), "bin_inside"),
    ]


def _paddle(s: float, _d: float) -> list[PrimSpec]:
    """A 1.36 m canoe paddle lying flat: T-grip, black shaft, red blade; centred on its length."""
    r = 0.016 * s
    return [
        PrimSpec("box", (0.02 * s, 0.07 * s, 0.015 * s), I3, (-0.66 * s, 0, -0.015 * s), "handle_black"),
        PrimSpec("cylinder", (r, r, 0.41 * s), ALONG_X, (-0.23 * s, 0, -r), "handle_black"),
        PrimSpec("box", (0.25 * s, 0.09 * s, 0.007 * s), I3, (0.43 * s, 0, -0.007 * s), "paddle_red"),
    ]


def _model_submarine(s: float, _d: float) -> list[PrimSpec]:
    """A 1.3 m model submarine on two cradles: hull, nose and tail, sail, rudder and stern planes."""
    r = 0.11 * s
    zc = -(r + 0.04 * s)
    return [
        PrimSpec("cylinder", (r, r, 0.45 * s), ALONG_X, (0, 0, zc), "sub_grey"),
        PrimSpec("ellipsoid", (0.15 * s, r, r), I3, (0.45 * s, 0, zc), "sub_grey"),
        PrimSpec("ellipsoid", (0.22 * s, r, r), I3, (-0.45 * s, 0, zc), "sub_grey"),
        PrimSpec("box", (0.12 * s, 0.03 * s, 0.08 * s), I3, (0.15 * s, 0, zc - r - 0.07 * s), "sub_black"),
        PrimSpec("box", (0.05 * s, 0.006 * s, 0.08 * s), I3, (-0.62 * s, 0, zc), "sub_black"),
        PrimSpec("box", (0.05 * s, 0.13 * s, 0.006 * s), I3, (-0.6 * s, 0, zc), "sub_black"),
        PrimSpec("box", (0.03 * s, 0.09 * s, 0.02 * s), I3, (0.25 * s, 0, -0.02 * s), "frame_grey"),
        PrimSpec("box", (0.03 * s, 0.09 * s, 0.02 * s), I3, (-0.25 * s, 0, -0.02 * s), "frame_grey"),
    ]


def _algae_height(s: float, depth: float) -> float:
    """Wall markings are centred a quarter of the depth above the floor (1 m in a 4 m tank), in a camera's view."""
    return 0.25 * depth


def _algae_marking(s: float, depth: float) -> list[PrimSpec]:
    """Algae growth on a wall: flat blotches 0.8 x 0.6 m, flush with the wall (place it with lean_against_wall;
    the object's x axis then points at the wall, 0.12 m away)."""
    rng = _rng("algae_marking")
    h = _algae_height(s, depth)
    prims = [PrimSpec("ellipsoid", (0.012, 0.3 * s, 0.22 * s), I3, (0.108, 0, -h), "algae_wall")]
    for _ in range(3):
        dy, dz = rng.uniform(-0.22, 0.22) * s, rng.uniform(-0.16, 0.16) * s
        prims.append(
            PrimSpec(
                "ellipsoid",
                (0.01, rng.uniform(0.08, 0.16) * s, rng.uniform(0.06, 0.12) * s),
                I3,
                (0.11, dy, -h + dz),
                "algae_wall",
            )
        )
    return prims


_DEFS: list[tuple[str, tuple[float, float, float], bool, Callable[[float, float], list[PrimSpec]]]] = [
    ("round_lobster_cage", (0.66, 0.66, 0.34), True, _round_cage),
    ("star_lobster_cage", (0.9, 0.9, 0.31), True, _star_cage),
    ("seaweed_green", (0.6, 0.6, 0.45), True, _seaweed("seaweed_green", 0.05, 9)),
    ("seaweed_blue", (0.6, 0.6, 0.45), True, _seaweed("seaweed_blue", 0.075, 6)),
    ("tire", (0.66, 0.66, 0.2), True, _tire),
    ("hand_net", (1.02, 0.4, 0.1), False, _hand_net),
    ("towfish_a", (1.0, 0.34, 0.18), True, _towfish_a),
    ("towfish_b", (0.98, 0.34, 0.34), True, _towfish_b),
    ("pipe_anchor", (1.8, 0.38, 0.27), False, _pipe_anchor),
    ("fish_cage", (1.2, 1.2, 1.0), True, _fish_cage),
    ("ladder", (0.05, 0.6, 0.0), False, _ladder),
    ("pipe", (2.0, 0.2, 0.16), True, _pipe),
    ("t_slot_structure", (1.0, 0.7, 0.76), False, _t_slot),
    ("large_hand_net", (1.7, 0.6, 0.16), False, _large_hand_net),
    ("stairs", (0.75, 0.64, 0.6), True, _stairs),
    ("recycling_bin", (0.52, 0.4, 0.39), True, _recycling_bin),
    ("trash_bin", (0.47, 0.47, 0.61), True, _trash_bin),
    ("paddle", (1.36, 0.18, 0.032), False, _paddle),
    ("model_submarine", (1.3, 0.26, 0.45), True, _model_submarine),
    ("algae_marking", (0.02, 0.8, 0.6), True, _algae_marking),
]

# classes whose ground-truth centre is not on the floor under them
_CENTRE_HEIGHTS: dict[str, Callable[[float, float], float]] = {"algae_marking": _algae_height}

CLASSES: dict[str, ObjectClass] = {
    name: ObjectClass(name, i, size, compact, build, _CENTRE_HEIGHTS.get(name))
    for i, (name, size, compact, build) in enumerate(_DEFS)
}


def class_size(name: str, scale: float, pool_depth: float) -> tuple[float, float, float]:
    """Extent (along x, along y, height) in metres of an object of this class."""
    sx, sy, sz = CLASSES[name].size
    if name == "ladder":
        return (0.05, 0.6 * scale, pool_depth)
    return (sx * scale, sy * scale, sz * scale)


def centre_height(name: str, scale: float, pool_depth: float) -> float:
    """Height of the object's ground-truth centre above the floor, metres."""
    fn = CLASSES[name].centre_height
    return fn(scale, pool_depth) if fn is not None else class_size(name, scale, pool_depth)[2] / 2
