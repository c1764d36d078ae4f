"""The dashboard's 3D scene: the Panda from pybullet's URDF, the tool frame, the goal with a
transform handle, the executed path as a trail and the learned field as arrows.

Poses on the wire are (x, y, z, qx, qy, qz, qw) in metres, world frame (the robot's base at
the origin); viser wants quaternions as (w, x, y, z): `wxyz` converts.
"""

from __future__ import annotations

import collections
from functools import partial
from pathlib import Path

import numpy as np
import viser

TRAIL_POINTS = 600  # positions kept of the executed path (about 20 s at 30 Hz)
TRAIL_MIN_STEP = 0.002  # m: a new trail point only when the tool moved that far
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

    return yourdfpy.URDF.load(str(path), filename_handler=partial(resolve, folder=path.parent),
                              build_collision_scene_graph=False, load_collision_meshes=False)


class RobotScene:
    """The scene nodes of one robot and the goal; every method is cheap and thread-safe
    (viser queues the updates for its own thread)."""

    def __init__(self, server: viser.ViserServer, urdf: Path | None = None):
        from viser.extras import ViserUrdf

        scene = server.scene
        scene.set_up_direction("+z")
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
        self._trail: collections.deque = collections.deque(maxlen=TRAIL_POINTS)
        self._trail_node = None
        self._field_node = None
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
        self._trail.clear()
        self._draw_trail()

    def _extend_trail(self, p: np.ndarray) -> None:
        if self._trail and np.linalg.norm(p - self._trail[-1]) < TRAIL_MIN_STEP:
            return
        self._trail.append(p)
        self._draw_trail()

    def _draw_trail(self) -> None:
        if len(self._trail) < 2:
            if self._trail_node is not None:
                self._trail_node.visible = False
            return
        points = np.asarray(self._trail)
        segments = np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)
        if self._trail_node is None:
            self._trail_node = self._scene.add_line_segments(
                "/trail", segments, colors=(255, 170, 0), line_width=3.0)
        else:
            self._trail_node.points = segments
            self._trail_node.visible = True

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
