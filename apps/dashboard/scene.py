"""The dashboard's 3D scene: the Panda from pybullet's URDF, the tool frame, the goal with a
transform handle, the executed path as a trail, the skill's demonstrations and the learned field
as arrows.

What the page costs per frame is what limits how often it shows the robot (docs/dashboard.md
"Measured"), so the scene is made cheap to draw: the URDF's meshes simplified to at most
MAX_FACES triangles each (101,000 in all -> about 20,000), no shadow maps, and a trail whose
finished pieces are never sent again.

Poses on the wire are (x, y, z, qx, qy, qz, qw) in metres, world frame (the robot's base at
the origin); viser wants quaternions as (w, x, y, z): `wxyz` converts.
"""

from __future__ import annotations

import collections
import time
from functools import partial
from pathlib import Path

import numpy as np
import viser

TRAIL_POINTS = 600  # positions kept of the executed path (about 20 s at 30 Hz)
TRAIL_CHUNK = 40  # positions per trail piece: only the newest piece is resent as it grows
TRAIL_MIN_STEP = 0.002  # m: a new trail point only when the tool moved that far
# s between two sends of the growing piece: a resend is a new line geometry in the page (upload
# and remount), which at every 40 Hz update cost a software-rendered page about a fifth of its
# frame rate (bench/bench_dashboard_render.py); the robot itself is still sent every update
TRAIL_SEND_PERIOD = 0.1
MAX_FACES = 1000  # triangles per mesh of the URDF, after simplification
DEMO_COLOR = (150, 90, 210)  # the demonstrations' lines (violet: apart from trail and field)
FINGER_OPENING = 0.04  # m per finger: the URDF's finger joint, shown open (not simulated)
ARROW_LENGTH = 0.06  # m drawn for the fastest arrow of the field slice
CAMERA_POSITION = (1.25, -1.05, 0.85)  # m: in front of the robot, to its right, above
CAMERA_LOOK_AT = (0.3, 0.0, 0.3)  # m: the middle of the workspace in front of the base


def panda_urdf() -> Path:
    """The Panda the simulator loads: pybullet_data's franka_panda/panda.urdf."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def wxyz(q_xyzw) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in q_xyzw)
    return (w, x, y, z)


def xyzw(q_wxyz) -> tuple[float, float, float, float]:
    w, x, y, z = (float(v) for v in q_wxyz)
    return (x, y, z, w)


def _load_urdf(path: Path):
    """The URDF with its meshes; pybullet_data names them ``package://meshes/...``, relative
    to the URDF's folder."""
    import yourdfpy

    def resolve(fname: str, folder: Path) -> str:
        return str(folder / fname.removeprefix("package://"))

    urdf = yourdfpy.URDF.load(str(path), filename_handler=partial(resolve, folder=path.parent),
                              build_collision_scene_graph=False, load_collision_meshes=False)
    geometry = urdf.scene.geometry
    for name in list(geometry):
        geometry[name] = simplified(geometry[name], MAX_FACES)
    return urdf


def simplified(mesh, max_faces: int):
    """``mesh`` with at most about ``max_faces`` triangles (quadric decimation), in its
    material's one colour (a simplified mesh has no texture coordinates; the Panda's texture
    is a palette of flat colours)."""
    import fast_simplification
    import trimesh

    if len(mesh.faces) <= max_faces:
        return mesh
    vertices, faces = fast_simplification.simplify(
        np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32),
        target_reduction=1.0 - max_faces / len(mesh.faces))
    material = getattr(mesh.visual, "material", None)
    color = material.main_color if material is not None else mesh.visual.main_color
    # a material, not per-face colours: those would unshare every vertex, and the shading of
    # a simplified mesh with a normal per face is speckled
    material = trimesh.visual.material.PBRMaterial(baseColorFactor=color, metallicFactor=0.0,
                                                   roughnessFactor=0.6)
    return trimesh.Trimesh(vertices, faces, visual=trimesh.visual.TextureVisuals(
        material=material))


class RobotScene:
    """The scene nodes of one robot and the goal; every method is cheap and thread-safe
    (viser queues the updates for its own thread)."""

    def __init__(self, server: viser.ViserServer, urdf: Path | None = None):
        from viser.extras import ViserUrdf

        scene = server.scene
        scene.set_up_direction("+z")
        scene.configure_default_lights(cast_shadow=False)  # shadow maps: passes of every mesh
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        scene.add_grid("/floor", width=1.6, height=1.6, cell_size=0.1, section_size=0.5)
        self._base = scene.add_frame("/robot", show_axes=False)
        self._urdf = ViserUrdf(server, _load_urdf(urdf or panda_urdf()), root_node_name="/robot")
        self.tool = scene.add_frame("/tool", axes_length=0.08, axes_radius=0.004)
        self.goal_handle = scene.add_transform_controls("/goal", scale=0.18,
                                                        disable_sliders=True)
        scene.add_frame("/goal/frame", axes_length=0.1, axes_radius=0.006)
        scene.add_icosphere("/goal/marker", radius=0.02, color=(240, 60, 60))
        self.goal_label = scene.add_label("/goal/label", "goal", position=(0.0, 0.0, 0.06))
        self._trail: list[np.ndarray] = []  # the newest piece's positions
        self._pieces: collections.deque = collections.deque()  # finished pieces' nodes
        self._trail_node = None  # the newest piece's node
        self._trail_count = 0  # pieces made (their names)
        self._trail_unsent = False  # the newest piece has points the page has not got
        self._trail_sent_at = 0.0  # time.monotonic() of its last send
        self._last_point = np.zeros(3)  # where the newest finished piece ends
        self._field_node = None
        self._demos_node = None
        self._scene = scene

    def show_robot(self, joint_positions, pose) -> None:
        """Joints (7,) rad and the tool pose (7,) measured by the simulator."""
        self._urdf.update_cfg(np.append(np.asarray(joint_positions, dtype=float)[:7],
                                        FINGER_OPENING))
        self.tool.position = tuple(float(v) for v in pose[:3])
        self.tool.wxyz = wxyz(pose[3:])
        self._extend_trail(np.asarray(pose[:3], dtype=float))

    def show_goal(self, pose) -> None:
        """Put the goal handle at ``pose`` (7,) (a refused drag snaps back with this)."""
        self.goal_handle.position = tuple(float(v) for v in pose[:3])
        self.goal_handle.wxyz = wxyz(pose[3:])

    def goal_pose(self) -> np.ndarray:
        """The handle's pose as (x, y, z, qx, qy, qz, qw)."""
        return np.array([*self.goal_handle.position, *xyzw(self.goal_handle.wxyz)])

    def clear_trail(self) -> None:
        for node in self._pieces:
            node.remove()
        self._pieces.clear()
        self._trail.clear()
        self._trail_unsent = False
        if self._trail_node is not None:
            self._trail_node.visible = False

    def _extend_trail(self, p: np.ndarray) -> None:
        if not self._trail or np.linalg.norm(p - self._trail[-1]) >= TRAIL_MIN_STEP:
            if not self._trail and self._pieces:  # a new piece goes on from the previous one
                self._trail.append(self._last_point)
            self._trail.append(p)
            self._trail_unsent = True
        finished = len(self._trail) >= TRAIL_CHUNK
        now = time.monotonic()
        if len(self._trail) < 2 or not self._trail_unsent or (
                not finished and now - self._trail_sent_at < TRAIL_SEND_PERIOD):
            return
        self._trail_unsent, self._trail_sent_at = False, now
        segments = _segments(np.asarray(self._trail))
        if self._trail_node is None:
            self._trail_count += 1
            self._trail_node = self._scene.add_line_segments(
                f"/trail/{self._trail_count}", segments, colors=(255, 170, 0), thickness=3.0,
                thickness_units="screen")
        else:
            self._trail_node.points = segments
            self._trail_node.visible = True
        if finished:  # never sent again
            self._pieces.append(self._trail_node)
            self._last_point, self._trail_node = p, None
            self._trail = []
            while len(self._pieces) * TRAIL_CHUNK > TRAIL_POINTS:
                self._pieces.popleft().remove()

    def show_demos(self, demos: list[np.ndarray]) -> None:
        """The demonstrations' paths, positions (T_i, 3) m in the world; [] hides them."""
        if not demos:
            if self._demos_node is not None:
                self._demos_node.visible = False
            return
        segments = np.concatenate([_segments(d) for d in demos if len(d) >= 2])
        if self._demos_node is None:
            self._demos_node = self._scene.add_line_segments(
                "/demos", segments, colors=DEMO_COLOR, thickness=3.0, thickness_units="screen")
        else:
            self._demos_node.points = segments
            self._demos_node.visible = True

    def show_field(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        """Arrows of the skill's linear velocity (N, 3) m/s at ``positions`` (N, 3) m, scaled
        so the fastest is ARROW_LENGTH long; an empty slice hides them."""
        if len(positions) == 0:
            if self._field_node is not None:
                self._field_node.visible = False
            return
        speed = float(np.max(np.linalg.norm(velocities, axis=1))) or 1.0
        ends = positions + velocities * (ARROW_LENGTH / speed)
        arrows = np.stack([positions, ends], axis=1).astype(np.float32)
        if self._field_node is None:
            self._field_node = self._scene.add_arrows("/field", arrows, colors=(40, 120, 255),
                                                      shaft_radius=0.002, head_radius=0.006,
                                                      head_length=0.012)
        else:
            self._field_node.points = arrows
            self._field_node.visible = True


def _segments(points: np.ndarray) -> np.ndarray:
    """The segments (N - 1, 2, 3) float32 joining ``points`` (N, 3) in order."""
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)
