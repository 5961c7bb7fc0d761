"""Configuration of the retargeter: typed dataclasses, one docstring per field (these
docstrings are the CLI's --help)."""

from __future__ import annotations

import dataclasses

from hoidata.errors import ConfigError
from retarget.terrain_config import OntoConfig

IK_SOLVERS: tuple[str, ...] = ("daqp", "quadprog", "osqp", "proxqp")
METHODS: tuple[str, ...] = ("batch", "mink", "placo")
#: The worlds a terrain file can be given in (`RetargetConfig.terrain_frame`).
TERRAIN_FRAMES = ("robot", "human")
#: Object mass the torque metrics assume when none is given, kg: the centre of the VAIC
#: paper's box-mass randomization range (1-2 kg, tab:domain_rand).
DEFAULT_OBJECT_MASS_KG = 1.5


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """Settings of the batched solver."""

    coarse_stride: int = 2
    """Coarse to fine in time (docs/retargeting.md, "Coarse to fine"): `coarse_iterations`
    on every coarse_stride-th frame of the clip (and its last), the penalties starting
    and ramping up in them, until settled; their solution, interpolated to every frame,
    then gets `fine_iterations` on every frame, until settled. A pass still unsettled at
    `max_iterations` makes the clip solved on every frame from the start after all
    (`iterations`, as with 1). Clips of fewer than three coarse frames are solved on
    every frame. 1: every frame from the start."""
    coarse_iterations: int = 11
    """Iterations of the coarse pass (at least; coarse_stride > 1)."""
    fine_iterations: int = 4
    """Iterations on every frame after the coarse pass (at least; coarse_stride > 1), the
    penalties at full weight."""
    iterations: int = 20
    """Gauss-Newton iterations over the whole clip from the start (at least): with
    coarse_stride 1, or where the coarse-to-fine passes do not settle."""
    max_iterations: int = 40
    """Most iterations of a pass: past its `coarse_iterations`, `fine_iterations` or
    `iterations` the solver goes on while the object's or the
    self penalty's deepest overlap exceeds `settle_depth_m`, or while a hand misses the
    object in more than `settle_contact_miss` of the frames it must touch it in. The
    solver's steps never quite vanish (an arm's turn about its own axis is nearly free),
    so these, what the report checks, say when it is done (docs/retargeting.md,
    "Settling"). At or below those: no check. With
    `exact_object_distance` off the object penalty measures neither overlap nor
    contact, and only the self overlap is checked."""
    settle_depth_m: float = 0.003
    """Deepest overlap of a capsule with the object (`BatchSolver._capsule_depth`) or of
    two with each other that a solution may keep to stop (the report's targets: 5 mm)."""
    settle_contact_m: float = 0.01
    """A hand touches the object when one of its capsules comes this close to the surface
    (the report's contact distance)."""
    settle_contact_miss: float = 0.01
    """Share of a hand's contact frames it may miss the object in to stop (the report's
    target keeps 98 %)."""
    damping: float = 1e-2
    """Levenberg-Marquardt damping added to the normal equations."""
    max_step: float = 0.4
    """Largest step of one coordinate per iteration (m or rad)."""
    accel_weight: float = 2.0
    """Cost of the second differences in time of every coordinate (per rad or m per
    frame squared at 30 fps; scaled with the clip's fps so that its motion is as smooth at
    any frame rate), solved exactly with the tasks: the clip is one banded system."""
    neutral_weight: float = 0.02
    """Pull of the joints towards the model's neutral pose (qpos0)."""
    floor_weight: float = 60.0
    """Penalty weight keeping collision geoms above the floor."""
    object_weight: float = 80.0
    """Penalty weight keeping collision geoms outside the object."""
    object_margin_m: float = 0.002
    """Distance to the object's surface below which the object penalty acts."""
    self_weight: float = 60.0
    """Penalty weight keeping the robot's collision geoms apart."""
    self_margin_m: float = 0.004
    """Distance between two robot geoms below which the self penalty acts."""
    penalty_band_m: float = 0.02
    """Geoms this much farther than a margin from the object or each other already enter
    the normal equations with a zero residual: they resist moving towards the surface, so
    that a step cannot jump deep inside, and the active set does not chatter."""
    band_weight_fraction: float = 0.01
    """Weight of those zero-residual rows relative to the penalty's."""
    exact_object_distance: bool = True
    """Exact closest points on the object's hull for the penalty (the default); False:
    the hull's face planes, exact inside and a lower bound outside that is faster but
    overstates how close an arm is to an edge, so that arms wrapped around a large box
    are held off it and the hands cannot reach its sides."""
    penalty_start: int = 3
    """Iterations on the tasks alone before the penalties join, so that they act on a
    pose that is already close."""
    penalty_ramp: int = 3
    """Iterations over which the penalties' weights then ramp up (geometrically, from
    1/100 of their weight): the hands reach the object's surface while the arms are
    gently pushed out of it, instead of the full penalty locking the arms where they
    first touched it."""

    def __post_init__(self):
        for name in ("coarse_stride", "iterations", "coarse_iterations"):
            if getattr(self, name) < 1:
                raise ConfigError(f"batch.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("fine_iterations", "max_iterations", "penalty_start", "penalty_ramp"):
            if getattr(self, name) < 0:
                raise ConfigError(f"batch.{name} must be >= 0, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class TaskWeights:
    """Costs of the IK tasks (position costs per metre, orientation costs per radian)."""

    pelvis_orientation: float = 2.0
    """The pelvis frame built from the hips and spine."""
    torso_orientation: float = 1.0
    """The torso frame built from the shoulders and pelvis."""
    hips: float = 2.0
    """Hip joint positions."""
    knees: float = 1.0
    """Knee positions."""
    feet_position: float = 6.0
    """Foot sites (soles): height from the human's foot clearance, locked in stance."""
    feet_orientation: float = 1.0
    """Feet kept flat, heading from the human's ankle-to-toe direction."""
    shoulders: float = 0.5
    """Shoulder positions."""
    elbows: float = 0.5
    """Elbow positions."""
    hands_free: float = 2.0
    """Wrist and hand points away from the object (scaled human positions)."""
    hands_contact: float = 12.0
    """Hand points on the object's surface while the human's hand is on it."""
    posture: float = 0.02
    """Pull towards the previous frame's joint angles (smoothness)."""


@dataclasses.dataclass(frozen=True)
class RetargetConfig:
    """How a clip is mapped onto the robot."""

    human_height_m: float | None = None
    """Body height of the subject; default: height_dict.pkl beside or above the clip,
    else the estimate from the skeleton's bone lengths."""
    scale: float | None = None
    """Uniform human-to-robot scale; default: robot standing height / human height."""
    method: str = "batch"
    """'batch': all frames in one Gauss-Newton problem with collision penalties and
    temporal smoothing (fast); 'mink': frame by frame with mink and hard collision
    limits in each QP (slower); 'placo': the mink method's tasks frame by frame with
    placo's solver, in placo's own Python environment (see placo_python)."""
    placo_python: str | None = None
    """Python interpreter that can import placo (placo pins pin 3.8 and numpy < 2.4, so it
    needs an environment of its own); default: $VAIC_PLACO_PYTHON, else this one."""
    ik_solver: str = "daqp"
    """QP solver for the mink method (daqp, quadprog, osqp, proxqp)."""
    ik_iterations: int = 12
    """Most IK iterations per frame (warm-started from the previous frame)."""
    ik_tolerance: float = 1e-4
    """A frame stops iterating when the joint-space step is below this (rad)."""
    ik_damping: float = 1e-3
    """Levenberg-Marquardt damping of the IK least squares."""
    contact_near_m: float = 0.02
    """A human hand this close to the object's surface (its nearest joint: wrist, hand or
    finger; inside counts) is fully in contact: the robot's hand is laid on the surface."""
    contact_far_m: float = 0.10
    """Beyond this distance the hand follows the scaled human wrist alone (blend between)."""
    contact_lead_frames: int = 2
    """Frames (at 30 fps; the same duration at other rates) by which the robot's hand
    reaches the surface before the human's and leaves it after."""
    hand_surface_margin_m: float = 0.004
    """Gap kept between the robot's hand geoms and the object's surface in contact."""
    stance_height_m: float = 0.03
    """A human foot whose clearance above its resting height is below this is in stance."""
    stance_speed_mps: float = 0.25
    """... and whose horizontal speed is below this."""
    stance_blend_frames: int = 3
    """Frames over which a locked stance foot blends in and out of its lock (at 30 fps;
    the same duration at other frame rates)."""
    swing_clearance_m: float = 0.04
    """Lowest sole height of a foot out of stance while the other foot stands, reached
    over three frames (at 30 fps) after lift-off and left over as many before touch-down:
    the foot leaves the floor before it travels instead of skimming it."""
    object_moving_speed_mps: float = 0.03
    """The object counts as handled (follows the robot's hands) above this speed ..."""
    object_lifted_m: float = 0.01
    """... or when its lowest point is this far above the floor."""
    object_scale: float = 1.0
    """Scale of the object the robot handles, about the centre of its base (the point
    under its bounding box's centre where it rests in the first frame): the robot's
    hands are placed on the scaled object's surface (box-scale augmentation)."""
    object_mass_kg: float = DEFAULT_OBJECT_MASS_KG
    """Mass of the object for the quality report's joint torques: carried by the robot's
    hands while they hold it off the floor (default: the centre of the paper's box-mass
    randomization range, 1-2 kg; OMOMO records no masses)."""
    floor_clearance_m: float = 0.0
    """No robot collision geom goes below this height (z) after the floor pass."""
    weights: TaskWeights = dataclasses.field(default_factory=TaskWeights)
    """IK task costs."""
    batch: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    """Settings of the batched solver."""
    terrain: str | None = None
    """A terrain file (MJCF of static box/mesh geoms, or a mesh whose components are
    convex) in the motion's world frame: support for the feet, contact surface for the
    hands, measured by the report (`vaic retarget --terrain FILE`)."""
    terrain_frame: str = "robot"
    """The world `terrain` is given in: "robot", the motion's (robot's) world, for a
    clip recorded on flat ground lifted onto the terrain; "human", the clip's own world,
    for a clip recorded on that terrain (the human stands on it; the terrain is scaled with
    the human into the robot's world, `retarget.terrain_human`)."""
    onto: OntoConfig = dataclasses.field(default_factory=OntoConfig)
    """A generated staircase or slope to lift the clip onto (`vaic retarget --onto`)."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(
                f"unknown method '{self.method}'; valid methods: {', '.join(METHODS)}"
            )
        if self.ik_solver not in IK_SOLVERS:
            raise ConfigError(
                f"unknown IK solver '{self.ik_solver}'; valid solvers: {', '.join(IK_SOLVERS)}"
            )
        if self.scale is not None and not (0.05 < self.scale < 20):
            raise ConfigError(f"scale must lie in (0.05, 20), got {self.scale}")
        if not (0.05 <= self.object_scale <= 20):
            raise ConfigError(f"object_scale must lie in [0.05, 20], got {self.object_scale}")
        if not (0.0 <= self.object_mass_kg <= 1000.0):
            raise ConfigError(f"object_mass_kg must lie in [0, 1000], got {self.object_mass_kg}")
        if self.terrain is not None and self.onto.kind is not None:
            raise ConfigError("give --terrain FILE or --onto, not both")
        if self.terrain_frame not in TERRAIN_FRAMES:
            raise ConfigError(
                f"unknown terrain_frame '{self.terrain_frame}'; valid frames: "
                f"{', '.join(TERRAIN_FRAMES)}"
            )
        if (self.terrain is not None or self.onto.kind is not None) and self.method != "batch":
            raise ConfigError("terrain (--terrain, --onto) needs the batch method")
        if self.ik_iterations < 1:
            raise ConfigError(f"ik_iterations must be >= 1, got {self.ik_iterations}")
        if not 0 <= self.contact_near_m < self.contact_far_m:
            raise ConfigError(
                f"need 0 <= contact_near_m < contact_far_m, got {self.contact_near_m}, {self.contact_far_m}"
            )
