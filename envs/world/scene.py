"""One MuJoCo model per problem: table, Panda, n free convex objects, overhead camera.

Built with `mujoco.MjSpec` and MJX-ready (`mjx.put_model` works): objects are convex
meshes of <= 32 vertices, the table is a box, the floor a plane, and no cylinder
primitives exist. The physics copies (settle, executor) turn the table box into a plane
at its top surface (`table_top_as_plane`). Geom groups: the table, floor and objects are
in group 0, the Panda's geoms in `ROBOT_GEOM_GROUP`, so ray casting can look through the
arm (envs.world.camera).

Object i is body "object_i" with a free joint whose qpos is its bottom-centre (world, m)
and orientation quaternion (w, x, y, z); its mesh is in the object frame, so the body
position equals the object's bottom-centre. A shape with convex parts
(`ObjectShape.parts`, a real household object) gets one colliding geom per part, in
`PART_GEOM_GROUP`, and its visual mesh as the geom "object_i_geom" that the camera sees,
which has no mass and collides with nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs.world.panda import HOME_QPOS, add_panda
from envs.world.problems import Problem

ROBOT_GEOM_GROUP = 1  # Geom group of every Panda geom.
PART_GEOM_GROUP = 3  # Convex collision parts of a multi-part object (the camera skips them).
TABLE_THICKNESS = 0.04  # Table top slab thickness (m).
OBJECT_DENSITY = 400.0  # kg/m^3: a 6 cm cube weighs about 86 g.
OBJECT_FRICTION = (0.8, 0.005, 0.0001)  # Sliding, torsional, rolling.
TABLE_FRICTION = (0.8, 0.005, 0.0001)
TIMESTEP = 0.004  # Physics step (s).
SOLVER_ITERATIONS = 20  # Constraint solver iterations (MJX cost scales with these).
LS_ITERATIONS = 10  # Line-search iterations.
CAMERA_HEIGHT = 1.0  # Overhead camera above the table top (m): above the arm at home.
CAMERA_ASPECT = 4.0 / 3.0  # Image width / height the camera is framed for.
CAMERA_VIEW_MARGIN = 0.04  # Extra visible border around the table (m).
# Overhead camera orientation: looks straight down, image right = world -y and image up =
# world +x (the robot's view across the table), so the table's long side (y) spans the
# image width. Quaternion (w, x, y, z) of a -90 deg turn about z.
CAMERA_QUAT = (np.sqrt(0.5), 0.0, 0.0, -np.sqrt(0.5))


@dataclass(frozen=True, eq=False)
class Scene:
    """A compiled scene and the ids/addresses jitted code indexes with.

    Attributes:
      mj_model: the compiled model.
      num_objects: n.
      obj_body_ids: int[n] body id of object i.
      obj_geom_ids: int[n] its mesh geom id.
      obj_qpos_adr: int[n] start of its free-joint qpos (pos xyz, quat wxyz).
      obj_dof_adr: int[n] start of its 6 dofs in qvel.
      table_geom_id: id of the table-top box geom.
      panda_qpos_adr: int[9] qpos address of panda_joint1..7, finger joints 1 and 2.
      home_qpos: f64[nq] Panda at HOME_QPOS, objects at the problem's start.
      problem: the problem it was built from.
      home_ctrl: f64[nu] actuator targets holding the Panda at home.
      camera_id: id of the "overhead" camera.
      floor_geom_id: id of the floor plane (z = 0).
      panda_dof_adr: int[9] dof addresses of the same joints.
      geom_object: int[ngeom] the object each geom belongs to (its parts and its visual
        geom), -1 for the others.
    """

    mj_model: mujoco.MjModel
    num_objects: int
    obj_body_ids: np.ndarray
    obj_geom_ids: np.ndarray
    obj_qpos_adr: np.ndarray
    obj_dof_adr: np.ndarray
    table_geom_id: int
    panda_qpos_adr: np.ndarray
    home_qpos: np.ndarray
    problem: Problem
    home_ctrl: np.ndarray
    camera_id: int
    floor_geom_id: int
    panda_dof_adr: np.ndarray
    geom_object: np.ndarray | None = None

    def object_geom_ids(self) -> np.ndarray:
        """int[G] every geom of every object (for one-geom objects, `obj_geom_ids`)."""
        if self.geom_object is None:
            return np.asarray(self.obj_geom_ids)
        return np.flatnonzero(self.geom_object >= 0)


def yaw_quat(yaw) -> np.ndarray:
    """f64[..., 4] quaternion (w, x, y, z) of a rotation by `yaw` (rad) about +z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw),
                     np.sin(yaw / 2)], axis=-1)


def _camera_fovy(problem: Problem) -> float:
    """Vertical field of view (deg) at which a CAMERA_ASPECT image covers the table."""
    hx, hy = np.asarray(problem.table_half_extents) + CAMERA_VIEW_MARGIN
    return float(np.rad2deg(2 * np.arctan(max(hx, hy / CAMERA_ASPECT) / CAMERA_HEIGHT)))


def build_scene(problem: Problem) -> Scene:
    """Compiles table, Panda (base at (0, 0, table_height)), objects and camera.

    Args:
      problem: the rearrangement problem; objects are placed at `problem.start_pos`.
    Returns:
      Scene with the compiled model and the ids and addresses of its parts.
    """
    if not isinstance(problem, Problem):
        raise ValueError(f"build_scene needs a Problem, got {type(problem).__name__}")
    n, top = problem.num_objects, problem.table_height
    spec = mujoco.MjSpec()
    spec.modelname = f"nerp_{problem.split}_{problem.seed}_{n}obj"
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.iterations = SOLVER_ITERATIONS
    spec.option.ls_iterations = LS_ITERATIONS
    spec.add_material(name="table_wood", rgba=[0.62, 0.6, 0.56, 1.0])
    spec.add_material(name="floor_grey", rgba=[0.3, 0.3, 0.32, 1.0])
    world = spec.worldbody
    box, mesh = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_MESH
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.0, 3.0, 0.1],
                   material="floor_grey")
    cx, cy = problem.table_center
    hx, hy = problem.table_half_extents
    world.add_geom(name="table", type=box, size=[hx, hy, TABLE_THICKNESS / 2],
                   pos=[cx, cy, top - TABLE_THICKNESS / 2], material="table_wood",
                   friction=list(TABLE_FRICTION))
    world.add_light(name="sun", pos=[cx, cy, top + 2.0], dir=[0.0, 0.0, -1.0],
                    type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    world.add_camera(name="overhead", pos=[cx, cy, top + CAMERA_HEIGHT],
                     quat=list(CAMERA_QUAT), fovy=_camera_fovy(problem))

    geoms_before = len(spec.geoms)
    panda = add_panda(spec, base_pos=(0.0, 0.0, top))
    for geom in spec.geoms[geoms_before:]:
        geom.group = ROBOT_GEOM_GROUP

    quats = yaw_quat(problem.yaw)
    for i, shape in enumerate(problem.shapes):
        body = world.add_body(name=f"object_{i}", pos=problem.start_pos[i].tolist(),
                              quat=quats[i].tolist())
        body.add_freejoint(name=f"object_{i}_joint")
        _add_object_geoms(spec, body, i, shape)

    model = spec.compile()
    name2id = lambda kind, name: mujoco.mj_name2id(model, kind, name)
    obj_type, jnt_type = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT
    body_ids = np.array([name2id(obj_type, f"object_{i}") for i in range(n)])
    joint_ids = np.array([name2id(jnt_type, f"object_{i}_joint") for i in range(n)])
    panda_joints = np.array([name2id(jnt_type, j) for j in panda["joints"]])
    if np.any(panda_joints < 0) or len(panda_joints) != 9:
        raise ValueError(f"add_panda returned unexpected joints {panda['joints']}")
    geom_ids = np.array([name2id(mujoco.mjtObj.mjOBJ_GEOM, f"object_{i}_geom")
                         for i in range(n)])
    qpos_adr, panda_qpos_adr = model.jnt_qposadr[joint_ids], model.jnt_qposadr[panda_joints]

    home = model.qpos0.copy()
    home[panda_qpos_adr] = np.asarray(panda["home_qpos"], dtype=np.float64)
    for i in range(n):
        home[qpos_adr[i]:qpos_adr[i] + 3] = problem.start_pos[i]
        home[qpos_adr[i] + 3:qpos_adr[i] + 7] = quats[i]
    home_ctrl = np.zeros(model.nu)
    for k, name in enumerate(panda["actuators"]):
        home_ctrl[name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, name)] = panda["home_ctrl"][k]
    geom_object = np.where(np.isin(model.geom_bodyid, body_ids),
                           np.searchsorted(body_ids, model.geom_bodyid), -1)
    if np.any(np.diff(body_ids) <= 0):
        raise ValueError("object bodies must be compiled in order")
    for a in (body_ids, geom_ids, qpos_adr, panda_qpos_adr, home, home_ctrl, geom_object):
        a.setflags(write=False)
    return Scene(
        mj_model=model, num_objects=n, obj_body_ids=body_ids, obj_geom_ids=geom_ids,
        obj_qpos_adr=qpos_adr, obj_dof_adr=model.jnt_dofadr[joint_ids],
        table_geom_id=name2id(mujoco.mjtObj.mjOBJ_GEOM, "table"),
        panda_qpos_adr=panda_qpos_adr, home_qpos=home, problem=problem, home_ctrl=home_ctrl,
        camera_id=name2id(mujoco.mjtObj.mjOBJ_CAMERA, "overhead"),
        floor_geom_id=name2id(mujoco.mjtObj.mjOBJ_GEOM, "floor"),
        panda_dof_adr=model.jnt_dofadr[panda_joints], geom_object=geom_object)


def _add_object_geoms(spec, body, i: int, shape) -> None:
    """Object i's geoms on `body`: its hull, or its convex parts and visual mesh."""
    mesh = mujoco.mjtGeom.mjGEOM_MESH
    if not shape.parts:
        spec.add_mesh(name=f"object_{i}_mesh", uservert=shape.vertices.ravel().tolist(),
                      userface=shape.faces.ravel().tolist())
        body.add_geom(name=f"object_{i}_geom", type=mesh, meshname=f"object_{i}_mesh",
                      rgba=list(shape.rgba), density=OBJECT_DENSITY,
                      friction=list(OBJECT_FRICTION), condim=3)
        return
    for k, part in enumerate(shape.parts):
        spec.add_mesh(name=f"object_{i}_part_{k}_mesh", uservert=part.ravel().tolist())
        body.add_geom(name=f"object_{i}_part_{k}", type=mesh,
                      meshname=f"object_{i}_part_{k}_mesh", rgba=list(shape.rgba),
                      density=OBJECT_DENSITY, friction=list(OBJECT_FRICTION), condim=3,
                      group=PART_GEOM_GROUP)
    vertices, faces = shape.visual if shape.visual is not None else (shape.vertices,
                                                                     shape.faces)
    spec.add_mesh(name=f"object_{i}_mesh", uservert=vertices.ravel().tolist(),
                  userface=faces.ravel().tolist(),
                  inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    body.add_geom(name=f"object_{i}_geom", type=mesh, meshname=f"object_{i}_mesh",
                  rgba=list(shape.rgba), density=0.0, contype=0, conaffinity=0)


def table_top_as_plane(model: mujoco.MjModel, table_geom: int) -> None:
    """Turns the table box of `model` (a physics copy of a scene's) into a plane at its
    top surface, in place; its friction and collision filters stay.

    MJX collides a box with a convex mesh by a separating-axis test whose edge axes
    misjudge a wide, thin box: on these scenes a capsule resting on the table got a
    contact 4.4 cm deep (C MuJoCo: none), which throws it off its spot. A plane uses the
    exact plane-convex collider in both MJX and C. The plane extends past the table's
    edges, so leaving the table shows as an object's bottom centre outside the table
    top, not as a fall (envs.physics.settle classifies it so).
    """
    if model.geom_type[table_geom] != mujoco.mjtGeom.mjGEOM_BOX:
        raise ValueError(f"geom {table_geom} is not the table box")
    model.geom_pos[table_geom, 2] += model.geom_size[table_geom, 2]
    model.geom_type[table_geom] = mujoco.mjtGeom.mjGEOM_PLANE
    model.geom_rbound[table_geom] = 0.0  # planes skip the bounding-sphere test
    model.geom_aabb[table_geom] = [0.0, 0.0, -5e9, 1e10, 1e10, 5e9]  # the half-space below


def object_qpos(scene: Scene, positions, qpos=None) -> np.ndarray:
    """f64[nq] copy of `qpos` (default `scene.home_qpos`) with the objects at `positions`.

    Args:
      positions: f[n,3] bottom-centre of each object (world, m); yaws stay the problem's.
      qpos: f[nq] base configuration (e.g. another Panda pose).
    """
    n, nq = scene.num_objects, scene.mj_model.nq
    positions = np.asarray(positions, dtype=np.float64)
    if positions.shape != (n, 3) or not np.all(np.isfinite(positions)):
        raise ValueError(f"positions must be finite with shape ({n}, 3), got {positions.shape}")
    out = np.array(scene.home_qpos if qpos is None else qpos, dtype=np.float64)
    if out.shape != (nq,) or not np.all(np.isfinite(out)):
        raise ValueError(f"qpos must be finite with shape ({nq},), got {out.shape}")
    idx = scene.obj_qpos_adr[:, None] + np.arange(7)
    out[idx] = np.concatenate([positions, yaw_quat(scene.problem.yaw)], axis=1)
    return out


def object_positions(scene: Scene, qpos) -> np.ndarray:
    """f64[n,3] bottom-centre of each object read from `qpos` f[nq] (or f[..., nq])."""
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.shape[-1] != scene.mj_model.nq:
        raise ValueError(f"qpos must end in nq={scene.mj_model.nq}, got {qpos.shape}")
    return qpos[..., scene.obj_qpos_adr[:, None] + np.arange(3)]
