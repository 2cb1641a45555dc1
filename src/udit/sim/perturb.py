"""Robustness conditions: seeded perturbations of a robosuite scene, applied at every reset.

The paper tests its policies on a real arm under weak light and darkness, distractor objects of the
task object's colour and a changed table; these are their simulated counterparts:

- ``lighting=normal|weak|dark|F``: every scene light and the headlight at F times their intensity
  (weak 0.35, dark 0.12, each seed jittering it by up to 15 %); ``normal`` is the unperturbed
  scene, the reference row of a robustness table.
- ``distractors=N[:COLOUR][:SHAPE]``: N extra objects (box, cylinder, ball; ``mixed`` by default)
  on the task's table or bin, never touching anything but the surface they stand on; COLOUR is
  ``random`` (default: a palette colour per object and seed), ``similar`` (the task object's own
  material, the paper's hardest case) or a palette colour.
- ``table=COLOUR|random`` and ``floor=COLOUR|random``: the surface's material tinted that colour
  (``random``: a palette colour per seed, never white or gray, which would look like the original).
- ``camera=small|large|M``: every observed camera moved M metres (small 0.02, large 0.05) in a
  seeded direction and turned by M x 100 degrees about a seeded axis; a camera mounted on the robot
  (the wrist camera) moves a quarter as far, and turns as far, as a wrist mount has millimetres to
  give, not a room.

Several may be combined (``lighting=weak+distractors=3``). A condition is part of the env_args
(``env_args["perturb"]``, a list of canonical strings), so every path that builds an environment from
env_args (in-process, worker processes, lockstep environments, ``udit eval --server``) builds the
same perturbed scene. Its draws come from its own generator, seeded by the episode's seed and the
condition, so the task objects and the robot start exactly where they start unperturbed, and a seed
gives the same scene every time. Lighting, colours and cameras are visual only: the physics of the
scene is untouched. Distractors enter through the task's model (``merge_objects``) when it is built.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from udit.errors import UditError
from udit.sim.tasks import has_room_for_distractors, look_alike

# Which scene a condition's text draws: cached evaluations record it, and one of another version is
# evaluated again. Raise it with any change to what a condition does (its draws, its defaults); a
# test holds a digest of the scenes per version, and fails on a change that keeps the old one.
SCENE_VERSION = 1
LIGHTING = {"normal": 1.0, "weak": 0.35, "dark": 0.12}
LIGHTING_JITTER = 0.15
CAMERA_SHIFT = {"small": 0.02, "large": 0.05}
DEGREES_PER_METRE = 100.0
MOUNTED_CAMERA_SHIFT = 0.25
SHAPES = ("box", "cylinder", "ball")
PALETTE = {
    "red": (0.85, 0.15, 0.12), "green": (0.15, 0.7, 0.2), "blue": (0.15, 0.3, 0.85), "yellow": (0.95, 0.85, 0.15),
    "orange": (0.95, 0.5, 0.1), "purple": (0.55, 0.2, 0.7), "white": (0.95, 0.95, 0.95), "black": (0.08, 0.08, 0.08),
    "gray": (0.5, 0.5, 0.5), "brown": (0.45, 0.3, 0.15), "cyan": (0.1, 0.75, 0.8), "pink": (0.95, 0.55, 0.7),
}
KINDS = ("lighting", "distractors", "table", "floor", "camera")
VISUAL_KINDS = ("lighting", "table", "floor", "camera")  # change only what cameras see
MAX_DISTRACTORS = 10
# Distractors stand within this distance of the surface's centre (clipped to the surface), where the
# task objects are and the cameras look, rather than anywhere on a 80 cm table.
DISTRACTOR_REACH = 0.25
DISTRACTOR_CLEARANCE = 0.02  # metres between a distractor and anything but its surface, at reset
DISTRACTOR_HALF_SIZE = (0.018, 0.026)  # like the task objects (Lift's cube is 0.02)
_PLACEMENT_TRIES = 500


@dataclass(frozen=True)
class Perturbation:
    """One parsed ``kind=value``; ``spec`` is its canonical text."""

    kind: str
    spec: str
    level: float = 1.0  # lighting factor or camera shift in metres
    count: int = 0  # distractors
    colour: str = "random"  # distractors, table, floor: random, similar or a palette name
    shape: str = "mixed"

    @property
    def visual(self) -> bool:
        return self.kind in VISUAL_KINDS


# Numbers as a user types them. str.isdigit, int() and float() also take other scripts' digits
# ('٣', '３'), and isdigit takes '²', which int() then refuses with a traceback; float() takes '1_0'.
COUNT = re.compile(r"[0-9]+", re.ASCII)
DECIMAL = re.compile(r"([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?", re.ASCII)


def _number(text: str, flag: str, spec: str, what: str, low: float, high: float) -> float:
    value = float(text) if DECIMAL.fullmatch(text) else float("nan")
    if not low < value <= high:
        raise UditError(f"{flag} {spec}: expected {what}, got {text!r}")
    return value


def _level(value: str, names: dict[str, float], flag: str, spec: str, what: str, high: float) -> tuple[str, float]:
    """A named level or a number, and its canonical text (a number that is a named level is its name)."""
    level = names[value] if value in names else _number(value, flag, spec, f"{', '.join(names)} or {what}", 0.0, high)
    name = next((n for n, v in names.items() if v == level), f"{level:g}")
    return name, level


def _colour(text: str, flag: str, spec: str, allowed: Iterable[str]) -> str:
    if text not in allowed:
        raise UditError(f"{flag} {spec}: unknown colour {text!r}; choose from {', '.join(allowed)}")
    return text


def parse_one(text: str, flag: str = "--perturb") -> Perturbation:
    """``kind=value`` -> a :class:`Perturbation` whose ``spec`` is canonical (one text per condition:
    its draws are seeded by it), or a one-line error naming ``flag`` and what was expected."""
    spec = text.strip()
    kind, sep, value = spec.partition("=")
    kind, value = kind.strip(), value.strip()
    if not sep or not value:
        raise UditError(f"{flag} {spec!r}: expected kind=value with kind one of {', '.join(KINDS)}")
    if kind not in KINDS:
        raise UditError(f"{flag} {spec}: unknown kind {kind!r}; choose from {', '.join(KINDS)}")
    given = f"{kind}={value}"
    if kind == "lighting":
        name, level = _level(value, LIGHTING, flag, given, "an intensity factor in (0, 2]", 2.0)
        return Perturbation(kind, f"lighting={name}", level=level)
    if kind == "camera":
        name, level = _level(value, CAMERA_SHIFT, flag, given, "a shift in metres in (0, 0.2]", 0.2)
        return Perturbation(kind, f"camera={name}", level=level)
    if kind in ("table", "floor"):
        return Perturbation(kind, given, colour=_colour(value, flag, given, ["random", *PALETTE]))
    count_text, *options = value.split(":")
    if not COUNT.fullmatch(count_text) or not 1 <= int(count_text) <= MAX_DISTRACTORS:
        raise UditError(f"{flag} {given}: expected distractors=N[:colour][:shape] with N in "
                        f"1..{MAX_DISTRACTORS}, got {count_text!r}")
    shapes = [o for o in options if o in (*SHAPES, "mixed")]
    colours = [_colour(o, flag, given, ["random", "similar", *PALETTE, *SHAPES, "mixed"])
               for o in options if o not in shapes]
    if len(shapes) > 1 or len(colours) > 1:
        twice = "shape" if len(shapes) > 1 else "colour"
        raise UditError(f"{flag} {given}: one {twice} for the distractors, got {' and '.join(shapes or colours)}")
    colour, shape = (colours or ["random"])[0], (shapes or ["mixed"])[0]
    # Canonical: the count, then a colour and a shape where they are not the defaults.
    canonical = ":".join([str(int(count_text)), *([colour] if colour != "random" else []),
                          *([shape] if shape != "mixed" else [])])
    return Perturbation(kind, f"distractors={canonical}", count=int(count_text), colour=colour, shape=shape)


def parse(specs: Sequence[str] | str | None, flag: str = "--perturb") -> list[Perturbation]:
    """One condition from ``flag``'s values (each may join several with ``+``); a kind at most once,
    and no empty part (an empty list is the unperturbed scene)."""
    if specs is None:
        return []
    texts = [specs] if isinstance(specs, str) else list(specs)
    if any(not t.strip() for text in texts for t in str(text).split("+")):
        raise UditError(f"{flag} {'+'.join(map(str, texts))!r}: an empty perturbation; expected kind=value, "
                        f"kind one of {', '.join(KINDS)}")
    parts = [parse_one(t, flag) for text in texts for t in str(text).split("+")]
    kinds = [p.kind for p in parts]
    twice = sorted({k for k in kinds if kinds.count(k) > 1})
    if twice:
        raise UditError(f"{flag}: {twice[0]} is given twice in one condition ({' + '.join(p.spec for p in parts)})")
    return parts


def condition_name(env_args: dict[str, Any]) -> str:
    """The condition of env_args (or of a result record, which names it the same way) as one string,
    ``none`` when unperturbed, for tables and file names."""
    return "+".join(env_args.get("perturb") or []) or "none"


def perturbed(env_args: dict[str, Any], specs: Sequence[str] | str | None) -> dict[str, Any]:
    """env_args whose environment is perturbed by ``specs`` (none: env_args without a condition)."""
    parts = parse(specs)
    clean = {k: v for k, v in env_args.items() if k != "perturb"}
    return {**clean, "perturb": [p.spec for p in parts]} if parts else clean


def check_applies(env_args: dict[str, Any], where: str, camera_keys: Sequence[str], flag: str = "--perturb") -> None:
    """Refuse a condition that cannot take effect: a visual one for a policy that acts on no camera
    image (``camera_keys`` empty: it would change nothing the policy sees, and a robustness row that
    was not perturbed must not exist), distractors where the task leaves them no room."""
    parts = parse(env_args.get("perturb"), flag)
    name = env_args.get("env_name")
    if any(p.kind == "distractors" for p in parts) and not has_room_for_distractors(name):
        raise UditError(f"{flag} distractors: {name}'s table has no room for them clear of the task")
    visual = [p.spec for p in parts if p.visual]
    if visual and not camera_keys:
        raise UditError(f"{flag} {visual[0]}: changes only camera images, and {where} acts on no camera "
                        "image (a low-dim policy); only distractors=N changes its scene")


# ---- the perturbed environment --------------------------------------------------------------------


def perturbed_class(env_class: type) -> type:
    """``env_class`` with the conditions in ``udit_perturbations`` applied to its model and resets."""
    cached = _CLASSES.get(env_class)
    if cached is not None:
        return cached

    def __init__(self: Any, *, udit_perturbations: list[Perturbation], **kwargs: Any) -> None:
        self.udit_perturbations = udit_perturbations
        self.udit_seed = 0  # udit.sim.env.reset sets the episode's seed before each reset
        self.udit_scene: _Scene | None = None
        env_class.__init__(self, **kwargs)

    def _load_model(self: Any) -> None:
        env_class._load_model(self)
        self.udit_distractors = _distractor_objects(self.udit_perturbations)
        self.model.merge_objects(self.udit_distractors)

    def _reset_internal(self: Any) -> None:
        env_class._reset_internal(self)
        if self.udit_scene is None or self.udit_scene.model is not self.sim.model._model:
            self.udit_scene = _Scene(self)  # a hard reset builds a new model
        self.udit_scene.apply(self, self.udit_seed)

    name = f"UditPerturbed{env_class.__name__}"
    cls = type(env_class)(name, (env_class,), {"__init__": __init__, "_load_model": _load_model,
                                               "_reset_internal": _reset_internal, "__module__": __name__})
    # robosuite's metaclass registers every environment class by name; this one is udit's own.
    from robosuite.environments.base import REGISTERED_ENVS

    REGISTERED_ENVS.pop(name, None)
    _CLASSES[env_class] = cls
    return cls


_CLASSES: dict[type, type] = {}


def _distractor_objects(parts: list[Perturbation]) -> list[Any]:
    """The distractors' robosuite objects: shapes and sizes are fixed when the model is built (they
    are its structure), drawn from the condition alone; colours and poses are drawn at each reset."""
    from robosuite.models.objects import BallObject, BoxObject, CylinderObject

    part = next((p for p in parts if p.kind == "distractors"), None)
    if part is None:
        return []
    rng = np.random.default_rng(_stable(part.spec))
    objects = []
    for i in range(part.count):
        shape = SHAPES[i % len(SHAPES)] if part.shape == "mixed" else part.shape
        half = float(rng.uniform(*DISTRACTOR_HALF_SIZE))
        name = f"udit_distractor{i}"
        if shape == "box":
            objects.append(BoxObject(name, size=[half, half, half], rgba=[0.5, 0.5, 0.5, 1]))
        elif shape == "cylinder":
            objects.append(CylinderObject(name, size=[half, 1.2 * half], rgba=[0.5, 0.5, 0.5, 1]))
        else:
            objects.append(BallObject(name, size=[half], rgba=[0.5, 0.5, 0.5, 1]))
    return objects


def _stable(text: str) -> int:
    """A seed from text that is the same in every process (``hash`` of a str is salted per process)."""
    return zlib.crc32(text.encode())


class _Scene:
    """What the conditions change in one compiled model, with the unperturbed values to start each
    reset from (robosuite keeps the model across resets, so last episode's changes are still there)."""

    def __init__(self, env: Any) -> None:
        import mujoco

        m = self.model = env.sim.model._model
        self.parts = env.udit_perturbations
        self.light = (m.light_diffuse.copy(), m.light_specular.copy(), m.light_ambient.copy())
        self.headlight = (m.vis.headlight.ambient.copy(), m.vis.headlight.diffuse.copy(),
                          m.vis.headlight.specular.copy())
        names = [c for c in (env.camera_names if env.use_camera_obs else [])]
        self.cameras = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in names]
        self.camera_pose = (m.cam_pos.copy(), m.cam_quat.copy())
        self.mat_rgba = m.mat_rgba.copy()
        # Only the surfaces a condition tints are looked up: an arena without one takes the other conditions.
        kinds = {p.kind for p in self.parts}
        self.surfaces = {s: _surface_material(m, env, s) for s in ("table", "floor") if s in kinds}
        self.distractors = getattr(env, "udit_distractors", [])

    def apply(self, env: Any, seed: int) -> None:
        m = self.model
        m.light_diffuse[:], m.light_specular[:], m.light_ambient[:] = self.light
        m.vis.headlight.ambient[:], m.vis.headlight.diffuse[:], m.vis.headlight.specular[:] = self.headlight
        m.cam_pos[:], m.cam_quat[:] = self.camera_pose
        m.mat_rgba[:] = self.mat_rgba
        for part in self.parts:
            # Each condition draws from its own generator: adding one leaves the others' draws alone.
            rng = np.random.default_rng([seed, _stable(part.spec)])
            getattr(self, f"_{part.kind}")(env, part, rng)

    def _lighting(self, env: Any, part: Perturbation, rng: np.random.Generator) -> None:
        factor = part.level if part.spec == "lighting=normal" else part.level * rng.uniform(
            1 - LIGHTING_JITTER, 1 + LIGHTING_JITTER)
        m = self.model
        for values in (m.light_diffuse, m.light_specular, m.light_ambient, m.vis.headlight.ambient,
                       m.vis.headlight.diffuse, m.vis.headlight.specular):
            values *= factor

    def _camera(self, env: Any, part: Perturbation, rng: np.random.Generator) -> None:
        import mujoco

        m = self.model
        for cam in self.cameras:
            direction = rng.normal(size=3)
            shift = part.level * (MOUNTED_CAMERA_SHIFT if m.cam_bodyid[cam] != 0 else 1.0)
            m.cam_pos[cam] += shift * direction / np.linalg.norm(direction)
            axis = rng.normal(size=3)
            turn = np.zeros(4)
            mujoco.mju_axisAngle2Quat(turn, axis / np.linalg.norm(axis), np.deg2rad(part.level * DEGREES_PER_METRE))
            quat = np.zeros(4)
            mujoco.mju_mulQuat(quat, m.cam_quat[cam].copy(), turn)
            m.cam_quat[cam] = quat

    def _tint(self, surface: str, part: Perturbation, rng: np.random.Generator) -> None:
        # A random surface colour is never white or gray, which would look like the original table and floor.
        choices = [c for c in PALETTE if c not in ("white", "gray")]
        name = choices[rng.integers(len(choices))] if part.colour == "random" else part.colour
        for mat in self.surfaces[surface]:
            self.model.mat_rgba[mat, :3] = PALETTE[name]

    def _table(self, env: Any, part: Perturbation, rng: np.random.Generator) -> None:
        self._tint("table", part, rng)

    def _floor(self, env: Any, part: Perturbation, rng: np.random.Generator) -> None:
        self._tint("floor", part, rng)

    def _distractors(self, env: Any, part: Perturbation, rng: np.random.Generator) -> None:
        _colour_distractors(env, self.distractors, part, rng)
        place_distractors(env, self.distractors, rng)


def _surface_material(m: Any, env: Any, surface: str) -> list[int]:
    """Material ids of the table (the bins, in a bins arena) or of the floor."""
    import mujoco

    geoms = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table_visual" if surface == "table" else "floor")]
    if surface == "table" and geoms[0] < 0:
        bins = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("bin1", "bin2")} - {-1}
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in bins]
    mats = sorted({int(m.geom_matid[g]) for g in geoms if g >= 0 and m.geom_matid[g] >= 0})
    if not mats:
        raise UditError(f"--perturb {surface}=...: udit finds no {surface} material in "
                        f"{type(env).__mro__[1].__name__}'s arena")
    return mats


def _colour_distractors(env: Any, objects: list[Any], part: Perturbation, rng: np.random.Generator) -> None:
    m = env.sim.model._model
    if part.colour == "similar":
        source = _geom_ids(m, look_alike(env, type(env).__mro__[1].__name__).visual_geoms)[0]
        matid, rgba = int(m.geom_matid[source]), m.geom_rgba[source].copy()
    for obj in objects:
        if part.colour != "similar":
            name = list(PALETTE)[rng.integers(len(PALETTE))] if part.colour == "random" else part.colour
            matid, rgba = -1, np.array([*PALETTE[name], 1.0])
        for g in _geom_ids(m, obj.visual_geoms):
            m.geom_matid[g], m.geom_rgba[g] = matid, rgba


def _geom_ids(m: Any, names: Sequence[str]) -> list[int]:
    import mujoco

    return [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]


def support_geom(env: Any) -> int:
    """The geom distractors stand on: the table top, or the floor of the bin the objects start in."""
    import mujoco

    m = env.sim.model._model
    table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table_collision")
    if table >= 0:
        return table
    bin1 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "bin1")
    boxes = [g for g in range(m.ngeom) if m.geom_bodyid[g] == bin1 and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
             and m.geom_contype[g] | m.geom_conaffinity[g]]
    if bin1 < 0 or not boxes:
        raise UditError(f"--perturb distractors=...: udit finds no table or bin to stand them on in "
                        f"{type(env).__mro__[1].__name__}")
    return max(boxes, key=lambda g: m.geom_size[g][0] * m.geom_size[g][1])


def place_distractors(env: Any, objects: list[Any], rng: np.random.Generator) -> None:
    """Stand each distractor on the support surface, turned about z, with its bounding box at least
    DISTRACTOR_CLEARANCE from the bounding box of every other collision geom (task objects, robot,
    fixtures, earlier distractors). Boxes aligned with the world axes over-cover every shape, so a
    clear pair of boxes is a clear pair of geoms; MuJoCo's own geom distance cannot be trusted here
    (for some box-box pairs it reports 0 m at 12 cm)."""
    import mujoco

    if not objects:
        return
    m, d = env.sim.model._model, env.sim.data._data
    support = support_geom(env)
    own = {g for obj in objects for g in _geom_ids(m, obj.contact_geoms)}
    # Every geom that collides, but the surface, the distractors themselves and the floor's plane.
    plane = mujoco.mjtGeom.mjGEOM_PLANE
    others = [g for g in range(m.ngeom) if g != support and g not in own and m.geom_type[g] != plane
              and m.geom_contype[g] | m.geom_conaffinity[g]]
    mujoco.mj_kinematics(m, d)
    centre, half = d.geom_xpos[support].copy(), m.geom_size[support]
    low, high = _world_boxes(m, d, others)
    for obj in objects:
        geoms = _geom_ids(m, obj.contact_geoms)
        joint = m.joint(obj.joints[0])
        radius = float(np.max(m.geom_rbound[geoms]))
        height = float(-obj.bottom_offset[2])
        reach = np.minimum(DISTRACTOR_REACH, half[:2] - radius - DISTRACTOR_CLEARANCE)
        for _ in range(_PLACEMENT_TRIES):
            xy = centre[:2] + rng.uniform(-reach, reach)
            yaw = rng.uniform(-np.pi, np.pi)
            z = centre[2] + half[2] + height + 1e-3
            d.qpos[joint.qposadr[0]: joint.qposadr[0] + 7] = [*xy, z, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            d.qvel[joint.dofadr[0]: joint.dofadr[0] + 6] = 0
            mujoco.mj_kinematics(m, d)
            own_low, own_high = _world_boxes(m, d, geoms)
            # Apart along some axis by the clearance, for every pair.
            gap = np.maximum(low[None] - own_high[:, None], own_low[:, None] - high[None]).max(axis=-1)
            if gap.min() >= DISTRACTOR_CLEARANCE:
                low, high = np.concatenate([low, own_low]), np.concatenate([high, own_high])
                break
        else:
            raise UditError(f"--perturb distractors={len(objects)}: no place for {obj.name} on the surface "
                            f"{DISTRACTOR_CLEARANCE * 100:.0f} cm from everything else after {_PLACEMENT_TRIES} "
                            "tries; use fewer distractors")
    mujoco.mj_forward(m, d)


def _world_boxes(m: Any, d: Any, geoms: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners [n, 3] of the world-axis-aligned boxes around ``geoms``' bounding boxes."""
    ids = np.asarray(geoms, dtype=int)
    rot = d.geom_xmat[ids].reshape(-1, 3, 3)
    centre = d.geom_xpos[ids] + np.einsum("nij,nj->ni", rot, m.geom_aabb[ids, :3])
    half = np.einsum("nij,nj->ni", np.abs(rot), m.geom_aabb[ids, 3:])
    return centre - half, centre + half
