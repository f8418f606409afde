"""Robot workcell scenes: an MJCF model plus its semantic map, loaded together.

A scene is two files with the same stem in :data:`SCENE_DIR` (``sim/scenes/``), written by
``sim/scenes/build_scenes.py``:

* ``<name>.xml`` -- a self-contained MJCF model (the UR5e + 2F-85 robot included, no meshes);
* ``<name>.ttl`` -- the semantic map: the scene's individuals in the namespace
  ``http://w3id.org/nrp/scene/<name>#`` (prefix ``scene:``), typed with the classes of
  ``nrp.ttl`` / ``shop.ttl``, each linked to its MJCF frame by ``nrp:hasFrameName``:
  features (``soma:RelevantPart`` s such as ``nrp:Hole``, ``nrp:Tip``, ``nrp:GraspPoint``)
  name MJCF *sites*, every other individual (products, furniture, the robot and its
  parts) names an MJCF *body*.

Usage::

    from nrp.kb.bridge import KnowledgeBase
    from nrp.sim.scene import load_scene

    with KnowledgeBase() as kb:
        scene = load_scene(kb, "lab")            # or a path to lab.xml / lab.ttl
        kb.query("instance_of(X, nrp:'Hook')")   # [{'X': 'http://w3id.org/nrp/scene/lab#ShelfMountingBar_0'}]
        scene.pose(scene.iri("ShelfMountingBar_0_tip"))   # world [x, y, z, qx, qy, qz, qw]
        scene.model, scene.data                  # MuJoCo, at the initial state (keyframe 'home')
        scene.unload(kb)

:func:`load_scene` checks the map against the MJCF and the knowledge base before loading
anything: a missing file, malformed Turtle (file and line), an individual without a type
or frame name, a type the knowledge base does not know, or a frame missing from the MJCF
raise :class:`SceneError` naming the file and every problem, and leave the knowledge base
unchanged. The map goes into the named graph ``scene/<name>``.

Poses are 7-vectors ``[x, y, z, qx, qy, qz, qw]`` (scalar-LAST quaternion, as everywhere
in nrp) in the MuJoCo world frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from nrp.formats.errors import InputError
from nrp.formats.namespaces import NRP, PREFIXES, SOMA, scene_namespace
from nrp.kb import queries
from nrp.kb.bridge import KnowledgeBase
from nrp.sim import robot as R
from nrp.sim.geometry import matrix_to_pose, pose_to_matrix

__all__ = ["SCENE_DIR", "Individual", "Scene", "SceneError", "list_scenes", "load_scene",
           "read_scene", "scene_graph", "grasp_tcp_pose", "prehang_tcp_pose"]

SCENE_DIR = Path(__file__).resolve().parent / "scenes"

RDF_TYPE = PREFIXES["rdf"] + "type"
FRAME_NAME = PREFIXES["nrp"] + "hasFrameName"
#: The feature properties of nrp.ttl: their objects are features, i.e. MJCF sites.
FEATURE_PROPERTIES = tuple(PREFIXES["nrp"] + p for p in ("hasFeature", "hasHole", "hasTip", "hasGraspPoint",
                                                          "hasBase"))
_META_NAMESPACES = (PREFIXES["owl"], PREFIXES["rdf"], PREFIXES["rdfs"])

#: Orientation of the TCP relative to a held product for :func:`grasp_tcp_pose`: the
#: approach axis (TCP z) along the product's +y (thickness, the hole's axis), the fingers
#: closing along the product's x (width), TCP y = -product z.
TCP_IN_PRODUCT = np.array([[1.0, 0.0, 0.0],
                           [0.0, 0.0, 1.0],
                           [0.0, -1.0, 0.0]])


class SceneError(InputError):
    """A scene's files are missing, malformed or inconsistent.

    ``file`` is the file at fault, ``problems`` the list of problems found (the message
    has one line per problem, each starting with the file name).
    """

    def __init__(self, file: str | Path, problems: list[str] | str):
        self.file = Path(file)
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("", "\n".join(f"{self.file.name}: {p}" for p in self.problems), str(self.file))

    def __str__(self) -> str:
        return self.message


@dataclass(frozen=True)
class Individual:
    """An individual of a scene's semantic map and the MJCF element carrying its pose."""

    iri: str
    types: list[str]            # asserted rdf:types (full IRIs, owl/rdf/rdfs ones left out)
    frame: str                  # MJCF body or site name
    kind: str                   # 'body' | 'site'


def scene_graph(name: str) -> str:
    """The knowledge-base graph of scene ``name``: ``scene/<name>``."""
    return f"scene/{name}"


def list_scenes(directory: str | Path = SCENE_DIR) -> list[str]:
    """The names of the scenes in ``directory`` (stems with both a ``.xml`` and a ``.ttl``)."""
    d = Path(directory)
    return sorted(p.stem for p in d.glob("*.xml") if p.with_suffix(".ttl").exists())


@dataclass
class Scene:
    """A loaded scene: the compiled MuJoCo model and data and the individuals of its map."""

    name: str
    xml_path: Path
    ttl_path: Path
    model: mujoco.MjModel
    data: mujoco.MjData
    individuals: dict[str, Individual]
    robots: list[str] = field(default_factory=list)     # IRIs of the nrp:Robot individuals
    features: dict[str, str] = field(default_factory=dict)  # feature IRI -> its thing's IRI

    @property
    def namespace(self) -> str:
        return scene_namespace(self.name)

    @property
    def graph(self) -> str:
        return scene_graph(self.name)

    def iri(self, local: str) -> str:
        """The full IRI of an individual of this scene: ``scene.iri("Table_0")``."""
        return local if local.startswith(("http://", "https://")) else self.namespace + local

    def of_type(self, type_iri: str) -> list[str]:
        """The individuals with ``type_iri`` among their *asserted* types (use the KB for inference)."""
        return [i.iri for i in self.individuals.values() if type_iri in i.types]

    def reset(self) -> None:
        """Put :attr:`data` back to the initial state (keyframe ``home`` if present) and forward it."""
        if self.model.nkey:
            key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, R.HOME_KEY)
            mujoco.mj_resetDataKeyframe(self.model, self.data, max(key, 0))
        else:
            mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def frame_matrix(self, iri: str, data: mujoco.MjData | None = None) -> np.ndarray:
        """(4, 4) world pose of an individual's body or site (in ``data``, default :attr:`data`)."""
        d = self.data if data is None else data
        try:
            ind = self.individuals[self.iri(iri)]
        except KeyError:
            raise KeyError(f"{iri!r} is not an individual of scene {self.name!r}") from None
        T = np.eye(4)
        if ind.kind == "site":
            sid = self.model.site(ind.frame).id
            T[:3, :3] = d.site_xmat[sid].reshape(3, 3)
            T[:3, 3] = d.site_xpos[sid]
        else:
            bid = self.model.body(ind.frame).id
            T[:3, :3] = d.xmat[bid].reshape(3, 3)
            T[:3, 3] = d.xpos[bid]
        return T

    def pose(self, iri: str, data: mujoco.MjData | None = None) -> np.ndarray:
        """(7,) world pose ``[x, y, z, qx, qy, qz, qw]`` of an individual's body or site."""
        T = self.frame_matrix(iri, data)
        return matrix_to_pose(T)

    @property
    def robot(self) -> str:
        """The IRI of the scene's robot (the first, if there are several)."""
        if not self.robots:
            raise SceneError(self.ttl_path, "the scene has no nrp:Robot")
        return self.robots[0]

    def robot_mount_matrix(self, robot: str | None = None) -> np.ndarray:
        """(4, 4) world pose of a robot's mount frame, the frame of :mod:`nrp.sim.kinematics`."""
        iri = self.robot if robot is None else self.iri(robot)
        ind = self.individuals[iri]
        if ind.frame != R.BASE_BODY and not ind.frame.endswith("/" + R.BASE_BODY):
            # the robot's own body is its mount frame (build_scenes.py makes it so)
            return self.frame_matrix(iri)
        return self.frame_matrix(iri) @ np.linalg.inv(R.base_in_mount())

    @property
    def robot_base_pose(self) -> np.ndarray:
        """(7,) world pose of the robot's mount frame: ``world_T_tcp = base @ Kinematics().fk(q)``."""
        T = self.robot_mount_matrix()
        return matrix_to_pose(T)

    def to_robot(self, pose_world, robot: str | None = None) -> np.ndarray:
        """A world pose (7,) or (4, 4) as a (7,) pose in the robot's mount (kinematics) frame."""
        T = np.linalg.inv(self.robot_mount_matrix(robot)) @ pose_to_matrix(pose_world)
        return matrix_to_pose(T)

    def unload(self, kb: KnowledgeBase) -> None:
        """Drop the scene's graph from the knowledge base."""
        kb.unload(self.graph)


# ------------------------------------------------------------------ tool poses
def grasp_tcp_pose(scene: Scene, product: str, standoff: float = 0.0,
                   data: mujoco.MjData | None = None) -> np.ndarray:
    """(7,) world TCP pose grasping ``product`` at its grasp point (its ``nrp:GraspPoint`` site).

    The approach axis (TCP z) is the product's +y (the hole's axis, normal to its large
    faces) and the fingers close along its width (x): a top-down grasp for a product lying
    on its back, a frontal one for a hanging product. ``standoff`` moves the TCP back along
    the approach axis (e.g. the pre-grasp pose, or fingertips clear of the support).
    """
    grasp = _feature(scene, product, "GraspPoint")
    T = scene.frame_matrix(grasp, data)
    T[:3, :3] = T[:3, :3] @ TCP_IN_PRODUCT
    T[:3, 3] -= standoff * T[:3, 2]
    return matrix_to_pose(T)


def prehang_tcp_pose(scene: Scene, product: str, bar: str, standoff: float = 0.05,
                     data: mujoco.MjData | None = None) -> np.ndarray:
    """(7,) world TCP pose holding ``product`` (grasped as in :func:`grasp_tcp_pose`) with its
    hole on the axis of ``bar``, ``standoff`` metres in front of the bar's tip, the hole's
    axis along the bar and the product upright (its z as close to world up as the bar allows).
    """
    d = scene.data if data is None else data
    tip = scene.frame_matrix(_feature(scene, bar, "Tip"), d)[:3, 3]
    root = scene.frame_matrix(bar, d)[:3, 3]
    axis = tip - root
    axis /= np.linalg.norm(axis)                # root -> tip
    y_p = -axis                                 # the product's hole axis points towards the wall
    x_p = np.cross(y_p, [0.0, 0.0, 1.0])
    if np.linalg.norm(x_p) < 1e-6:
        raise ValueError(f"bar {bar!r} is vertical")
    x_p /= np.linalg.norm(x_p)
    z_p = np.cross(x_p, y_p)
    Rp = np.column_stack([x_p, y_p, z_p])
    # feature offsets in the product frame, from the model
    P = scene.frame_matrix(product, d)
    hole = (np.linalg.inv(P) @ scene.frame_matrix(_feature(scene, product, "Hole"), d))[:3, 3]
    grasp = (np.linalg.inv(P) @ scene.frame_matrix(_feature(scene, product, "GraspPoint"), d))[:3, 3]
    origin = tip + standoff * axis - Rp @ hole
    T = np.eye(4)
    T[:3, :3] = Rp @ TCP_IN_PRODUCT
    T[:3, 3] = origin + Rp @ grasp
    return matrix_to_pose(T)


def _feature(scene: Scene, thing: str, local_type: str) -> str:
    thing = scene.iri(thing)
    type_iri = PREFIXES["nrp"] + local_type
    for feature, owner in scene.features.items():
        if owner == thing and type_iri in scene.individuals[feature].types:
            return feature
    raise KeyError(f"{thing} has no nrp:{local_type} in scene {scene.name!r}")


# ------------------------------------------------------------------ loading
def _resolve(scene: str | Path) -> tuple[str, Path, Path]:
    p = Path(scene)
    if p.suffix in (".xml", ".ttl"):
        base = p.with_suffix("")
    elif isinstance(scene, str) and "/" not in scene and not p.is_absolute():
        base = SCENE_DIR / scene
    else:
        base = p
    return base.name, base.with_suffix(".xml"), base.with_suffix(".ttl")


def _short(iri: str, ns: str) -> str:
    if iri.startswith(ns):
        return "scene:" + iri[len(ns):]
    for prefix, pns in PREFIXES.items():
        if iri.startswith(pns):
            return f"{prefix}:{iri[len(pns):]}"
    return f"<{iri}>"


def _read_turtle(ttl: Path):
    import rdflib
    from rdflib.plugins.parsers.notation3 import BadSyntax

    g = rdflib.Graph()
    try:
        g.parse(ttl, format="turtle")
    except BadSyntax as exc:
        raise SceneError(ttl, f"line {exc.lines + 1}: malformed Turtle: {exc._why}") from None
    except Exception as exc:  # noqa: BLE001 - any other parser failure is a malformed file
        raise SceneError(ttl, f"malformed Turtle: {exc}") from None
    return g


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, n: int) -> set[str]:
    return {mujoco.mj_id2name(model, obj, i) or "" for i in range(n)} - {""}


def read_scene(kb: KnowledgeBase, scene: str | Path) -> Scene:
    """Read and check a scene against the knowledge base's classes, without loading its map.

    Raises :class:`SceneError` (see :func:`load_scene`).
    """
    import rdflib

    name, xml, ttl = _resolve(scene)
    for f in (xml, ttl):
        if not f.exists():
            raise SceneError(f, f"no such file ({f})")
    try:
        model = mujoco.MjModel.from_xml_path(str(xml))
    except Exception as exc:  # noqa: BLE001 - MuJoCo reports parse and compile errors as ValueError
        raise SceneError(xml, f"MJCF does not load: {exc}") from None
    g = _read_turtle(ttl)

    ns = scene_namespace(name)
    bodies = _names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody)
    sites = _names(model, mujoco.mjtObj.mjOBJ_SITE, model.nsite)
    owl_ontology = PREFIXES["owl"] + "Ontology"

    # the individuals: every typed subject (ontology headers aside) and every scene-namespace IRI
    subjects: set[str] = set()
    for s, o in g.subject_objects(rdflib.RDF.type):
        if isinstance(s, rdflib.URIRef) and str(o) != owl_ontology:
            subjects.add(str(s))
    for s, _p, o in g:
        for term in (s, o):
            if isinstance(term, rdflib.URIRef) and str(term).startswith(ns):
                subjects.add(str(term))
    subjects -= {str(s) for s in g.subjects(rdflib.RDF.type, rdflib.URIRef(owl_ontology))}

    features: dict[str, str] = {}
    for prop in FEATURE_PROPERTIES:
        for s, o in g.subject_objects(rdflib.URIRef(prop)):
            features[str(o)] = str(s)

    class_known: dict[str, bool] = {}
    is_part: dict[str, bool] = {}
    is_robot: dict[str, bool] = {}

    def known(t: str) -> bool:
        if t not in class_known:
            class_known[t] = queries.is_class(kb, t)
            if class_known[t]:
                is_part[t] = queries.is_subclass(kb, t, SOMA + "RelevantPart")
                is_robot[t] = queries.is_subclass(kb, t, NRP + "Robot")
        return class_known[t]

    problems: list[str] = []
    individuals: dict[str, Individual] = {}
    robots: list[str] = []
    for iri in sorted(subjects):
        who = _short(iri, ns)
        s = rdflib.URIRef(iri)
        types = sorted(str(t) for t in g.objects(s, rdflib.RDF.type)
                       if not str(t).startswith(_META_NAMESPACES))
        if not types:
            problems.append(f"{who}: no rdf:type")
        for t in types:
            if not known(t):
                problems.append(f"{who}: type {_short(t, ns)} is not a class the knowledge base knows")
        frames = sorted(str(f) for f in g.objects(s, rdflib.URIRef(FRAME_NAME)))
        site = iri in features or any(is_part.get(t, False) for t in types)
        kind = "site" if site else "body"
        if not frames:
            problems.append(f"{who}: no frame name (nrp:hasFrameName)")
            continue
        if len(frames) > 1:
            problems.append(f"{who}: {len(frames)} frame names {frames}; one expected")
            continue
        frame = frames[0]
        if frame not in (sites if site else bodies):
            other = " (it is a body; features are sites)" if site and frame in bodies else (
                " (it is a site; things are bodies)" if not site and frame in sites else "")
            problems.append(f"{who}: {kind} {frame!r} is not in {xml.name}{other}")
            continue
        individuals[iri] = Individual(iri, types, frame, kind)
        if any(is_robot.get(t, False) for t in types):
            robots.append(iri)
    if problems:
        raise SceneError(ttl, problems)

    data = mujoco.MjData(model)
    result = Scene(name=name, xml_path=xml, ttl_path=ttl, model=model, data=data, individuals=individuals,
                   robots=robots, features={f: t for f, t in features.items() if f in individuals})
    result.reset()
    return result


def load_scene(kb: KnowledgeBase, scene: str | Path) -> Scene:
    """Load scene ``scene`` (a name in :data:`SCENE_DIR`, or a path to its ``.xml`` or ``.ttl``).

    Checks the MJCF and the semantic map (see the module docstring), then loads the map
    into graph ``scene/<name>`` (replacing what it held) and returns the :class:`Scene` with
    its data at the initial state. On any problem raises :class:`SceneError` and leaves the
    knowledge base unchanged.
    """
    result = read_scene(kb, scene)
    kb.load(result.ttl_path, graph=result.graph)
    return result
