"""Procedural objects of the VAIC tasks: a box, a cart and a skateboard.

Each object is built from MuJoCo primitives (boxes, cylinders, capsules) into an
`MjSpec` with one free root body named after the object. Its parameters are a frozen
dataclass; every randomized field has a range (`<Params>.RANGES`), and
`sample_params(kind, rng)` draws each one uniformly inside it, the domain randomization
of the policy's training. The mass ranges follow the VAIC paper's domain-randomization
table (box 1-2 kg, cart body 11-13 kg, skateboard deck 2-5 kg); the geometric and joint
ranges are this toolkit's choice around real objects of that kind (docs/objects.md).

Frames: z up, metres, x forward. The box's origin is its centre; the cart's and the
skateboard's origin lies on the floor under their centre, so that placed at z = 0 their
wheels touch the floor (`ProceduralObject.rest_height_m` is the origin's height when the
object rests on the floor). The cart's handle is at its rear (-x): it is pushed towards
+x. Collision geoms are in group 3, their visual twins in group 2 (no contacts).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import mujoco
import numpy as np

from hoidata.errors import ConfigError

PROCEDURAL_KINDS = ("box", "cart", "skateboard")

VISUAL_GROUP = 2
COLLISION_GROUP = 3

_BOX = mujoco.mjtGeom.mjGEOM_BOX
_CYL = mujoco.mjtGeom.mjGEOM_CYLINDER
_CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
_SPHERE = mujoco.mjtGeom.mjGEOM_SPHERE
_HINGE = mujoco.mjtJoint.mjJNT_HINGE
#: Rotates a geom's z axis onto the y axis (wheels and axles roll about y).
_Z_TO_Y = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]


@dataclasses.dataclass(frozen=True)
class BoxParams:
    """A rigid box to carry. Ranges (uniform): length 0.3-0.5 m, width 0.3-0.5 m,
    height 0.2-0.45 m, mass 1-2 kg, sliding friction 0.6-1.0."""

    length_m: float = 0.4
    """Extent along x."""
    width_m: float = 0.4
    """Extent along y."""
    height_m: float = 0.32
    """Extent along z."""
    mass_kg: float = 1.5
    """Total mass (uniform density)."""
    friction: float = 0.8
    """Sliding friction coefficient of its faces."""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "length_m": (0.3, 0.5),
        "width_m": (0.3, 0.5),
        "height_m": (0.2, 0.45),
        "mass_kg": (1.0, 2.0),
        "friction": (0.6, 1.0),
    }


@dataclasses.dataclass(frozen=True)
class CartParams:
    """A push cart: a flat deck on four wheels (rolling hinges about y, with axle
    friction and damping) and a handle bar at its rear. Ranges (uniform): body (deck +
    handle) mass 11-13 kg, deck 0.6-0.8 x 0.4-0.55 m, wheel radius 0.05-0.075 m, wheel
    width 0.025-0.04 m, wheel mass 0.2-0.4 kg, wheel damping 0.001-0.01 N m s/rad,
    wheel axle friction (frictionloss) 0.005-0.05 N m, tyre friction 0.8-1.2, handle
    bar height 0.85-1.0 m above the floor."""

    body_mass_kg: float = 12.0
    """Mass of the cart body: deck and handle, the wheels excluded."""
    length_m: float = 0.7
    """Deck length (x)."""
    width_m: float = 0.48
    """Deck width (y)."""
    wheel_radius_m: float = 0.0625
    wheel_width_m: float = 0.032
    wheel_mass_kg: float = 0.3
    """Mass of each wheel."""
    wheel_damping: float = 0.005
    """Viscous damping of each wheel's hinge, N m s/rad."""
    wheel_frictionloss: float = 0.02
    """Dry (Coulomb) friction of each wheel's axle, N m."""
    wheel_friction: float = 1.0
    """Sliding friction of the tyres on the floor."""
    handle_height_m: float = 0.92
    """Height of the handle bar's axis above the floor."""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "body_mass_kg": (11.0, 13.0),
        "length_m": (0.6, 0.8),
        "width_m": (0.4, 0.55),
        "wheel_radius_m": (0.05, 0.075),
        "wheel_width_m": (0.025, 0.04),
        "wheel_mass_kg": (0.2, 0.4),
        "wheel_damping": (0.001, 0.01),
        "wheel_frictionloss": (0.005, 0.05),
        "wheel_friction": (0.8, 1.2),
        "handle_height_m": (0.85, 1.0),
    }


@dataclasses.dataclass(frozen=True)
class SkateboardParams:
    """A skateboard: a deck on two trucks, each pivoting on a sprung kingpin (a hinge
    tilted 45 deg in the x-z plane, so that leaning the deck steers the truck), with two
    wheels on rolling hinges (armature and damping). Ranges (uniform): deck mass 2-5 kg,
    deck 0.7-0.84 x 0.19-0.23 m, 0.01-0.016 m thick, wheelbase 0.36-0.46 m, truck mass
    0.3-0.4 kg, truck stiffness 20-60 N m/rad, truck damping 0.2-1.0 N m s/rad, wheel
    radius 0.026-0.03 m, wheel width 0.03-0.045 m, wheel mass 0.08-0.12 kg, wheel
    armature 1e-5-1e-4 kg m^2, wheel damping 1e-5-1e-4 N m s/rad, tyre friction
    0.8-1.2."""

    deck_mass_kg: float = 3.5
    deck_length_m: float = 0.78
    deck_width_m: float = 0.21
    deck_thickness_m: float = 0.013
    wheelbase_m: float = 0.41
    """Distance between the two trucks' axles (x)."""
    truck_mass_kg: float = 0.35
    """Mass of each truck (baseplate and hanger), wheels excluded."""
    truck_stiffness: float = 40.0
    """Stiffness of each truck's pivot (the bushings), N m/rad."""
    truck_damping: float = 0.5
    """Damping of each truck's pivot, N m s/rad."""
    wheel_radius_m: float = 0.028
    wheel_width_m: float = 0.038
    wheel_mass_kg: float = 0.1
    wheel_armature: float = 5e-5
    """Rotor inertia added to each wheel's hinge, kg m^2."""
    wheel_damping: float = 5e-5
    """Viscous damping of each wheel's hinge, N m s/rad."""
    wheel_friction: float = 1.0
    """Sliding friction of the wheels on the floor."""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "deck_mass_kg": (2.0, 5.0),
        "deck_length_m": (0.7, 0.84),
        "deck_width_m": (0.19, 0.23),
        "deck_thickness_m": (0.01, 0.016),
        "wheelbase_m": (0.36, 0.46),
        "truck_mass_kg": (0.3, 0.4),
        "truck_stiffness": (20.0, 60.0),
        "truck_damping": (0.2, 1.0),
        "wheel_radius_m": (0.026, 0.03),
        "wheel_width_m": (0.03, 0.045),
        "wheel_mass_kg": (0.08, 0.12),
        "wheel_armature": (1e-5, 1e-4),
        "wheel_damping": (1e-5, 1e-4),
        "wheel_friction": (0.8, 1.2),
    }


#: Fixed skateboard geometry: truck height (baseplate to axle) and pivot limit.
SKATE_TRUCK_HEIGHT_M = 0.045
SKATE_TRUCK_RANGE_RAD = 0.25
SKATE_KINGPIN_TILT_RAD = math.radians(45.0)
#: Fixed cart geometry.
CART_DECK_THICKNESS_M = 0.03
CART_DECK_CLEARANCE_M = 0.01
CART_HANDLE_RADIUS_M = 0.015

PARAMS_TYPES: dict[str, type] = {
    "box": BoxParams,
    "cart": CartParams,
    "skateboard": SkateboardParams,
}
#: The field each kind's main mass goes to (`mass_kg` of build_object).
MASS_FIELD = {"box": "mass_kg", "cart": "body_mass_kg", "skateboard": "deck_mass_kg"}


@dataclasses.dataclass
class ProceduralObject:
    """A procedural object: its spec (explicit inertials, visual and collision geoms),
    parameters and surface."""

    name: str
    kind: str
    spec: mujoco.MjSpec
    params: Any
    """The kind's parameter dataclass."""
    vertices: np.ndarray
    """(V, 3) surface of the collision geoms, object frame (for the template)."""
    faces: np.ndarray
    rest_height_m: float
    """Height of the object frame's origin when the object rests upright on the floor."""

    @property
    def xml(self) -> str:
        return self.spec.to_xml()


def _check_kind(kind: str) -> str:
    if kind not in PARAMS_TYPES:
        raise ConfigError(
            f"unknown procedural object '{kind}'; expected one of {', '.join(PROCEDURAL_KINDS)}"
        )
    return kind


def param_ranges(kind: str) -> dict[str, tuple[float, float]]:
    """The randomization range of each parameter of a kind."""
    return dict(PARAMS_TYPES[_check_kind(kind)].RANGES)


def sample_params(kind: str, rng: np.random.Generator | int | None = None, **overrides: float):
    """Parameters of a kind: each field drawn uniformly in its range from `rng` (a
    Generator or a seed), or the nominal defaults when `rng` is None; `overrides` set
    fields explicitly (they are checked for sign and geometry, not against the range)."""
    cls = PARAMS_TYPES[_check_kind(kind)]
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ConfigError(
            f"unknown {kind} parameter(s) {', '.join(unknown)}; expected: {', '.join(names)}"
        )
    values: dict[str, float] = {}
    if rng is not None:
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        for field in names:
            low, high = cls.RANGES[field]
            values[field] = float(gen.uniform(low, high))
    for key, value in overrides.items():
        try:
            values[key] = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{kind} parameter '{key}' must be a number, got {value!r}") from None
    params = cls(**values)
    _validate(kind, params)
    return params


#: Parameters that may be 0 (no damping, no friction); all others must be positive.
_MAY_BE_ZERO = frozenset(
    {"wheel_damping", "wheel_frictionloss", "wheel_armature", "truck_damping", "truck_stiffness"}
)


def _validate(kind: str, params: Any) -> None:
    for field in dataclasses.fields(params):
        value = getattr(params, field.name)
        if field.name in _MAY_BE_ZERO:
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"{kind} parameter '{field.name}' must be >= 0, got {value}")
        elif not np.isfinite(value) or value <= 0:
            raise ConfigError(f"{kind} parameter '{field.name}' must be > 0, got {value}")
    if kind == "cart":
        deck_top = 2 * params.wheel_radius_m + CART_DECK_CLEARANCE_M + CART_DECK_THICKNESS_M
        if params.handle_height_m <= deck_top + 0.1:
            raise ConfigError(
                f"cart handle_height_m {params.handle_height_m} must be at least 0.1 m above "
                f"the deck top ({deck_top:.3f} m)"
            )
        if 2 * params.wheel_radius_m + 0.04 > params.length_m:
            raise ConfigError("cart wheels do not fit under the deck: length_m too short")
    if kind == "skateboard" and params.wheelbase_m + 2 * params.wheel_radius_m > (
        params.deck_length_m
    ):
        raise ConfigError(
            f"skateboard wheelbase_m {params.wheelbase_m} with wheels of radius "
            f"{params.wheel_radius_m} does not fit under a deck of {params.deck_length_m} m"
        )


def _new_spec(name: str) -> tuple[mujoco.MjSpec, mujoco.MjsBody]:
    spec = mujoco.MjSpec()
    spec.modelname = name
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    body = spec.worldbody.add_body(name=name)
    body.add_freejoint(name=f"{name}_root")
    return spec, body


def _geom(body, name: str, gtype, size, mass: float, pos=(0, 0, 0), quat=(1, 0, 0, 0), **kw):
    size = [float(s) for s in size] + [0.0] * (3 - len(size))
    return body.add_geom(
        name=name,
        type=gtype,
        size=size,
        pos=[float(p) for p in pos],
        quat=[float(q) for q in quat],
        mass=float(mass),
        group=COLLISION_GROUP,
        **kw,
    )


def _finish(spec: mujoco.MjSpec, colors: Mapping[str, tuple[float, ...]]) -> None:
    """Freeze every body's inertia (computed from the collision geoms' masses) as an
    explicit inertial, then add a visual twin (group 2, no contacts) of each geom."""
    try:
        model = spec.compile()
    except ValueError as exc:
        raise ConfigError(f"procedural object does not compile: {exc}") from None
    for body in spec.bodies:
        if body.name in ("", "world"):
            continue
        b = model.body(body.name).id
        body.explicitinertial = True
        body.mass = float(model.body_mass[b])
        body.ipos = model.body_ipos[b].tolist()
        body.iquat = model.body_iquat[b].tolist()
        body.inertia = model.body_inertia[b].tolist()
    for geom in list(spec.geoms):
        body = geom.parent
        rgba = next((c for key, c in colors.items() if key in geom.name), (0.6, 0.6, 0.6, 1.0))
        geom.rgba = [0.5, 0.5, 0.9, 0.4]
        body.add_geom(
            name=f"{geom.name}_visual",
            type=geom.type,
            size=list(geom.size),
            pos=list(geom.pos),
            quat=list(geom.quat),
            contype=0,
            conaffinity=0,
            group=VISUAL_GROUP,
            density=0.0,
            rgba=list(rgba),
        )


def make_box(
    params: BoxParams | None = None,
    *,
    name: str = "box",
    rng: np.random.Generator | int | None = None,
) -> ProceduralObject:
    """A box (`BoxParams`; sampled from `rng` when `params` is None and `rng` is given,
    else the nominal box). Origin at its centre."""
    p = params if params is not None else sample_params("box", rng)
    _validate("box", p)
    spec, body = _new_spec(name)
    half = [p.length_m / 2, p.width_m / 2, p.height_m / 2]
    _geom(body, f"{name}_collision", _BOX, half, p.mass_kg, friction=[p.friction, 0.005, 0.0001])
    _finish(spec, {"": (0.85, 0.65, 0.4, 1.0)})
    return _result(name, "box", spec, p, rest_height_m=p.height_m / 2)


def make_cart(
    params: CartParams | None = None,
    *,
    name: str = "cart",
    rng: np.random.Generator | int | None = None,
) -> ProceduralObject:
    """A push cart (`CartParams`). Origin on the floor under the deck's centre; bodies
    `<name>` (deck and handle) and `<name>_wheel_{fl,fr,rl,rr}` with hinges of the same
    names; a site `<name>_handle` at the middle of the handle bar."""
    p = params if params is not None else sample_params("cart", rng)
    _validate("cart", p)
    spec, body = _new_spec(name)
    r, t = p.wheel_radius_m, CART_DECK_THICKNESS_M
    deck_z = 2 * r + CART_DECK_CLEARANCE_M + t / 2
    deck_top = deck_z + t / 2
    rad = CART_HANDLE_RADIUS_M
    post_x = -p.length_m / 2 + rad
    post_y = p.width_m / 2 - rad
    post_half = (p.handle_height_m - deck_top) / 2
    bar_half = post_y
    # Mass split by volume between the deck, the two posts and the bar.
    volumes = np.array(
        [
            p.length_m * p.width_m * t,
            2 * math.pi * rad**2 * 2 * post_half,
            math.pi * rad**2 * 2 * bar_half,
        ]
    )
    masses = p.body_mass_kg * volumes / volumes.sum()
    _geom(
        body,
        f"{name}_deck",
        _BOX,
        [p.length_m / 2, p.width_m / 2, t / 2],
        masses[0],
        (0, 0, deck_z),
    )
    for side, y in (("left", post_y), ("right", -post_y)):
        _geom(
            body,
            f"{name}_handle_post_{side}",
            _CAPSULE,
            [rad, post_half],
            masses[1] / 2,
            (post_x, y, deck_top + post_half),
        )
    _geom(
        body,
        f"{name}_handle_bar",
        _CAPSULE,
        [rad, bar_half],
        masses[2],
        (post_x, 0, p.handle_height_m),
        _Z_TO_Y,
    )
    body.add_site(
        name=f"{name}_handle", pos=[post_x, 0.0, p.handle_height_m], size=[0.02, 0.02, 0.02]
    )
    wheel_x = p.length_m / 2 - r - 0.02
    wheel_y = p.width_m / 2 - p.wheel_width_m / 2
    for tag, x, y in (
        ("fl", wheel_x, wheel_y),
        ("fr", wheel_x, -wheel_y),
        ("rl", -wheel_x, wheel_y),
        ("rr", -wheel_x, -wheel_y),
    ):
        wheel = body.add_body(name=f"{name}_wheel_{tag}", pos=[x, y, r])
        wheel.add_joint(
            name=f"{name}_wheel_{tag}",
            type=_HINGE,
            axis=[0.0, 1.0, 0.0],
            damping=p.wheel_damping,
            frictionloss=p.wheel_frictionloss,
        )
        _geom(
            wheel,
            f"{name}_wheel_{tag}_tyre",
            _CYL,
            [r, p.wheel_width_m / 2],
            p.wheel_mass_kg,
            quat=_Z_TO_Y,
            friction=[p.wheel_friction, 0.005, 0.0001],
        )
    _finish(spec, {"wheel": (0.15, 0.15, 0.15, 1.0), "": (0.3, 0.45, 0.7, 1.0)})
    return _result(name, "cart", spec, p, rest_height_m=0.0)


def make_skateboard(
    params: SkateboardParams | None = None,
    *,
    name: str = "skateboard",
    rng: np.random.Generator | int | None = None,
) -> ProceduralObject:
    """A skateboard (`SkateboardParams`). Origin on the floor under the deck's centre;
    bodies `<name>` (deck), `<name>_truck_{front,rear}` (pivot hinges of the same names)
    and `<name>_wheel_{fl,fr,rl,rr}` (rolling hinges of the same names)."""
    p = params if params is not None else sample_params("skateboard", rng)
    _validate("skateboard", p)
    spec, body = _new_spec(name)
    r, h = p.wheel_radius_m, SKATE_TRUCK_HEIGHT_M
    deck_bottom = r + h
    deck_z = deck_bottom + p.deck_thickness_m / 2
    half_deck = [p.deck_length_m / 2, p.deck_width_m / 2, p.deck_thickness_m / 2]
    _geom(body, f"{name}_deck", _BOX, half_deck, p.deck_mass_kg, (0, 0, deck_z))
    axle_half = p.deck_width_m / 2 - p.wheel_width_m / 2
    base_half = [0.04, 0.03, 0.006]
    hanger_rad = 0.008
    # Truck mass: baseplate and hanger, split by volume.
    v_base = 8 * base_half[0] * base_half[1] * base_half[2]
    v_hanger = math.pi * hanger_rad**2 * 2 * axle_half
    v_kingpin = math.pi * 0.012**2 * (h - hanger_rad - 2 * base_half[2])
    vols = np.array([v_base, v_hanger, v_kingpin])
    tm = p.truck_mass_kg * vols / vols.sum()
    for end, sign in (("front", 1.0), ("rear", -1.0)):
        truck = body.add_body(name=f"{name}_truck_{end}", pos=[sign * p.wheelbase_m / 2, 0.0, r])
        # The kingpin axis leans towards the board's centre; rolling the deck steers.
        axis = [-sign * math.sin(SKATE_KINGPIN_TILT_RAD), 0.0, math.cos(SKATE_KINGPIN_TILT_RAD)]
        truck.add_joint(
            name=f"{name}_truck_{end}",
            type=_HINGE,
            axis=axis,
            pos=[0.0, 0.0, h - base_half[2]],
            stiffness=p.truck_stiffness,
            damping=p.truck_damping,
            range=[-SKATE_TRUCK_RANGE_RAD, SKATE_TRUCK_RANGE_RAD],
        )
        _geom(truck, f"{name}_truck_{end}_base", _BOX, base_half, tm[0], (0, 0, h - base_half[2]))
        _geom(
            truck,
            f"{name}_truck_{end}_hanger",
            _CAPSULE,
            [hanger_rad, axle_half],
            tm[1],
            quat=_Z_TO_Y,
        )
        kp_half = (h - hanger_rad - 2 * base_half[2]) / 2
        _geom(
            truck,
            f"{name}_truck_{end}_kingpin",
            _CYL,
            [0.012, kp_half],
            tm[2],
            (0, 0, hanger_rad + kp_half),
        )
        for side, y in (("l", axle_half), ("r", -axle_half)):
            tag = f"{end[0]}{side}"
            wheel = truck.add_body(name=f"{name}_wheel_{tag}", pos=[0.0, y, 0.0])
            wheel.add_joint(
                name=f"{name}_wheel_{tag}",
                type=_HINGE,
                axis=[0.0, 1.0, 0.0],
                damping=p.wheel_damping,
                armature=p.wheel_armature,
            )
            _geom(
                wheel,
                f"{name}_wheel_{tag}_tyre",
                _CYL,
                [r, p.wheel_width_m / 2],
                p.wheel_mass_kg,
                quat=_Z_TO_Y,
                friction=[p.wheel_friction, 0.005, 0.0001],
            )
            # Wheels sit under the deck: never let them collide with it.
            spec.add_exclude(bodyname1=name, bodyname2=f"{name}_wheel_{tag}")
    _finish(
        spec,
        {
            "wheel": (0.95, 0.9, 0.75, 1.0),
            "truck": (0.7, 0.7, 0.72, 1.0),
            "": (0.45, 0.3, 0.2, 1.0),
        },
    )
    return _result(name, "skateboard", spec, p, rest_height_m=0.0)


MAKERS = {"box": make_box, "cart": make_cart, "skateboard": make_skateboard}


def make_object(
    kind: str,
    *,
    name: str | None = None,
    rng: np.random.Generator | int | None = None,
    **overrides: float,
) -> ProceduralObject:
    """A procedural object of `kind`, parameters sampled from `rng` (or nominal when it
    is None) with `overrides` set explicitly."""
    params = sample_params(kind, rng, **overrides)
    return MAKERS[kind](params, name=name or kind)


def _primitive(gtype: int, size: np.ndarray):
    import trimesh

    if gtype == _BOX:
        return trimesh.creation.box(extents=2 * size[:3])
    if gtype == _CYL:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=32)
    if gtype == _CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 16])
    if gtype == _SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    raise ConfigError(f"no surface for geom type {gtype}")


def collision_surface(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of the union of a model's collision geoms (group 3) in the
    default pose (qpos0), in the world frame, which is the object frame for an object
    compiled alone."""
    import trimesh

    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    meshes = []
    for g in range(model.ngeom):
        if int(model.geom_group[g]) != COLLISION_GROUP:
            continue
        mesh = _primitive(int(model.geom_type[g]), np.asarray(model.geom_size[g]))
        transform = np.eye(4)
        transform[:3, :3] = data.geom_xmat[g].reshape(3, 3)
        transform[:3, 3] = data.geom_xpos[g]
        mesh.apply_transform(transform)
        meshes.append(mesh)
    combined = trimesh.util.concatenate(meshes)
    return np.asarray(combined.vertices), np.asarray(combined.faces)


def _result(name: str, kind: str, spec: mujoco.MjSpec, params: Any, rest_height_m: float):
    model = spec.compile()
    vertices, faces = collision_surface(model)
    return ProceduralObject(
        name=name,
        kind=kind,
        spec=spec,
        params=params,
        vertices=vertices,
        faces=faces,
        rest_height_m=float(rest_height_m),
    )
