"""SAPIEN 3 simulated rig: an articulated pan-tilt with a camera, a textured planar target on a
trajectory, a ground plane, a far wall and lights, in one scene.

World frame as in :mod:`dvs_hw.trajectory`: x forward, y left, z up, the pan-tilt's joint axes
meet at the origin. Pan turns about world z, tilt about the pan link's y, so a positive pan turns
the optical axis left and a positive tilt turns it down: the default
:class:`~dvs_hw.kinematics.KinematicsConfig` maps camera rates to these joints. The joints are
PhysX velocity drives (stiffness 0, damping, force limit, friction 0): a commanded rate is
reached with a first-order lag ``I/damping`` and an acceleration bound ``force_limit/I``.

Ground truth is computed from the true poses (the camera link's pose read back from PhysX, the
target's pose on its trajectory) with the same formulas as :mod:`dvs_hw.planar.rig`. Physics
steps at ``physics_dt`` up to each time the loop's clock asks for (lockstep with a simulated
clock; with ``loop.clock: wall`` the world follows the wall clock instead).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from dvs_hw.context import BuildContext
from dvs_hw.kinematics import X_FORWARD_Z_UP
from dvs_hw.planar.textures import background_texture, load_texture
from dvs_hw.simrig import JointRange, SimCamera, SimRig, SimRigConfig
from dvs_hw.trajectory import R_FACING
from dvs_hw.types import (
    FloatArray,
    Frame,
    GroundTruth,
    JointRates,
    JointState,
    TemplateView,
)

from . import vulkan

vulkan.choose_icd()  # before sapien is imported: it reads VK_ICD_FILENAMES at import
import sapien  # noqa: E402

# OpenCV camera axes (x right, y down, z forward) in a SAPIEN camera's frame (x forward, y left,
# z up): R_world_cv = R_world_sapien @ CV_IN_SAPIEN.
CV_IN_SAPIEN = np.asarray(X_FORWARD_Z_UP, float)

# Link inertias (kg m^2) the drive defaults are tuned for: lag = I/damping = 20 ms and an
# acceleration bound force_limit/I = 60 rad/s^2 on both joints.
PAN_INERTIA = (0.003, 0.003, 0.003)
TILT_INERTIA = (0.001, 0.001, 0.001)
PAN_EFFECTIVE_INERTIA = PAN_INERTIA[2] + TILT_INERTIA[2]


class JointConfig(JointRange):
    damping: tuple[float, float] = Field(
        (PAN_EFFECTIVE_INERTIA / 0.02, TILT_INERTIA[1] / 0.02),
        description="velocity-drive damping (N m s/rad), pan and tilt: lag = I/damping with "
        f"I = {PAN_EFFECTIVE_INERTIA:g} (pan) and {TILT_INERTIA[1]:g} (tilt) kg m^2")
    force_limit: tuple[float, float] = Field(
        (PAN_EFFECTIVE_INERTIA * 60.0, TILT_INERTIA[1] * 60.0),
        description="drive torque limits (N m), pan and tilt: acceleration bound = limit/I")
    friction: float = Field(0.0, ge=0, description="joint friction (SAPIEN's default 0.05 "
                            "makes velocity drives fall short or stick)")


class SapienConfig(SimRigConfig):
    plugin: Literal["sapien"] = "sapien"
    near: float = Field(0.05, gt=0, description="near clipping plane (m)")
    far: float = Field(100.0, gt=0, description="far clipping plane (m)")
    target_material: Literal["emissive", "lit"] = Field(
        "emissive", description="emissive: the target shows its texture whatever the lighting "
        "(the template matches every view); lit: shaded by the scene's lights")
    board_thickness: float = Field(
        0.002, ge=0, le=0.1, description="the backing board behind the textured face (m): its "
        "bright edge shows beside the target when it turns (a 2 cm board made the template "
        "tracker lose a 46 px target at 55-60 deg); 0: the face alone")
    joints: JointConfig = Field(default_factory=JointConfig)
    ground: bool = True
    ground_height: float = Field(-1.0, lt=0, description="ground plane z (m), below the rig")
    background: Literal["wall", "none"] = Field("wall", description="a far textured wall at "
                                                "x = 12 m, 96 m wide, 36 m high")
    ambient: float = Field(0.35, ge=0, description="ambient light level")
    light: float = Field(2.5, ge=0, description="directional light level")
    shadows: bool = Field(False, description="directional shadows (slower on a CPU renderer)")
    supersample: int = Field(
        1, ge=1, le=4, description="render at this many times the resolution and area-average "
        "down: anti-aliasing. A small or oblique target otherwise aliases (its texture is "
        "sampled, not filtered) and a template tracker's correlation flickers; costs s^2 in "
        "render time")


class SapienJoints:
    """The pan-tilt's two joints as seen from outside the physics thread.

    ``command``/``state``/``limits`` are thread-safe (a serial emulator thread may command while
    the loop thread steps the physics): a command is stored and applied to the drives before the
    next physics step; ``state`` is the joint state read back after the last step."""

    def __init__(self, config: JointConfig) -> None:
        self.config = config
        self.limits = config.limits()
        self._lock = threading.Lock()
        self._cmd = np.zeros(2)
        self._dirty = True
        self._set_q: FloatArray | None = None
        self._state = JointState(*np.radians(config.initial_deg))

    def command(self, rates: JointRates) -> None:
        r = self.config.rate_max
        with self._lock:
            self._cmd = np.clip(rates.as_array(), -r, r)
            self._dirty = True

    def set_position(self, pan: float, tilt: float) -> None:
        """Teleport the joints (at rest) before the next physics step, within the limits."""
        with self._lock:
            self._set_q = np.clip([pan, tilt], self.limits.lower(), self.limits.upper())

    def state(self) -> JointState:
        with self._lock:
            return self._state

    def commanded(self) -> JointRates:
        with self._lock:
            return JointRates.from_array(self._cmd)

    # physics thread only ---------------------------------------------------------------
    def _take(self) -> tuple[FloatArray | None, FloatArray | None]:
        with self._lock:
            cmd = self._cmd.copy() if self._dirty else None
            q, self._set_q = self._set_q, None
            self._dirty = False
            return cmd, q

    def _publish(self, state: JointState) -> None:
        with self._lock:
            self._state = state


def _pose(R: FloatArray, p: FloatArray) -> sapien.Pose:
    T = np.eye(4, dtype=np.float32)
    T[:3, :3], T[:3, 3] = R, p
    return sapien.Pose(T)


def _quad(width: float, height: float, material: sapien.render.RenderMaterial,
          repeat: tuple[float, float] = (1.0, 1.0)) -> sapien.render.RenderShapeTriangleMesh:
    """A textured rectangle in its local x-y plane, seen from its -z side with the texture
    upright (u along +x, v along +y; tiled ``repeat`` times): the plane frame of
    :mod:`dvs_hw.geometry`. Built as a mesh rather than SAPIEN's plane primitive, which shows
    its texture transposed."""
    w, h = width / 2, height / 2
    v = np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32) * np.asarray(repeat, np.float32)
    n = np.tile(np.array([[0, 0, -1]], np.float32), (4, 1))
    tri = np.array([[0, 2, 1], [0, 3, 2]], np.uint32)  # counter-clockwise seen from -z
    return sapien.render.RenderShapeTriangleMesh(v, tri, n, uv, material)


def _checker(n: int = 2, px: int = 16) -> NDArray[np.uint8]:
    """Low-contrast grey-green checkerboard: makes pan and tilt motion visible in snapshots."""
    idx = (np.add.outer(np.arange(n * px) // px, np.arange(n * px) // px) % 2).astype(np.float32)
    g = 95 + 35 * idx
    return np.dstack([g * 0.85, g * 1.0, g * 0.9]).clip(0, 255).astype(np.uint8)


_GLOBALS_SET = False
# SAPIEN frees its render context, compiled shaders included, when the last render system goes;
# the next rig would pay the first-frame shader compilation again (5-10 s on lavapipe). One
# render system kept for the process keeps the context warm across rigs (tests, experiments).
_KEEPALIVE: list[Any] = []


def _shader_dir() -> str:
    """SAPIEN's ``minimal`` rasterisation shader: lit, no post-processing; fastest on CPU."""
    from importlib import resources

    return str(resources.files("sapien") / "vulkan_shader" / "minimal")


def _set_render_globals() -> None:
    """uint8 colour pictures (no float conversion): must precede camera creation."""
    global _GLOBALS_SET
    if not _GLOBALS_SET:
        sapien.render.set_picture_format("Color", "r8g8b8a8unorm")
        _GLOBALS_SET = True


class SapienRig(SimRig):
    """One SAPIEN scene: the camera and the actuator this rig hands out share it."""

    Config = SapienConfig
    joints: SapienJoints

    def __init__(self, config: SapienConfig | None = None,
                 context: BuildContext | None = None) -> None:
        super().__init__(config or SapienConfig(), context or BuildContext())
        self.cfg: SapienConfig = self.config  # type: ignore[assignment]
        self._tmp: Path | None = None
        self.render_ms = 0.0
        self.physics_steps = 0
        self.joints = SapienJoints(self.cfg.joints)
        self._camera = SapienCamera(self)

    # lifecycle ------------------------------------------------------------------------
    def on_configure(self) -> None:
        c = self.cfg
        ctx: BuildContext = self.context
        self._setup_target()
        self.texture = load_texture(c.texture, ctx.resolve)
        self._tmp = Path(tempfile.mkdtemp(prefix="dvs-sapien-"))
        try:
            self._build_scene()
        except BaseException:
            self._cleanup()
            raise
        q0 = np.radians(c.joints.initial_deg)
        self.articulation.set_qpos(q0.astype(np.float32))
        self._read_state()

    def on_close(self) -> None:
        self._cleanup()

    def _cleanup(self) -> None:
        for name in ("scene", "articulation", "cam", "template_cam", "target"):
            self.__dict__.pop(name, None)
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def stats(self) -> dict[str, Any]:
        return {"physics_steps": self.physics_steps, "render_ms_last": round(self.render_ms, 3)}

    # scene ----------------------------------------------------------------------------
    def _texture(self, name: str, img: NDArray[np.uint8]) -> sapien.render.RenderTexture2D:
        assert self._tmp is not None
        path = self._tmp / f"{name}.png"
        cv2.imwrite(str(path), img)
        # clamped edges: repeat would bleed the opposite border into the target's outline
        return sapien.render.RenderTexture2D(str(path), address_mode="edge")

    def _build_scene(self) -> None:
        c = self.cfg
        _set_render_globals()
        try:
            render = sapien.render.RenderSystem()
        except RuntimeError as e:
            raise vulkan.no_device_error(e) from e
        if not _KEEPALIVE:
            _KEEPALIVE.append(sapien.render.RenderSystem())
        scene = sapien.Scene([sapien.physx.PhysxCpuSystem(), render])
        scene.set_timestep(c.physics_dt)
        self.scene = scene
        scene.set_ambient_light([c.ambient] * 3)
        if c.light > 0:
            scene.add_directional_light([0.6, 0.4, -1.0], [c.light] * 3, shadow=c.shadows,
                                        position=[0, 0, 4], shadow_scale=15.0,
                                        shadow_near=-20.0, shadow_far=20.0)
            scene.add_directional_light([-0.3, -0.6, -0.4], [0.4 * c.light] * 3)

        if c.ground:
            mat = sapien.render.RenderMaterial(base_color=[1, 1, 1, 1], roughness=0.9,
                                               specular=0.1)
            mat.base_color_texture = self._texture("ground", _checker())
            b = scene.create_actor_builder()
            b.add_plane_collision(sapien.Pose([0, 0, c.ground_height],
                                              [0.7071068, 0, -0.7071068, 0]))
            b.set_physx_body_type("static")
            ground = b.build_entity()
            ground.name = "ground"
            # local z down, so the seen (-z) side faces up; 60 m x 60 m, 1 m squares
            shape = _quad(60.0, 60.0, mat, (30.0, 30.0))
            shape.local_pose = sapien.Pose([0.0, 0, c.ground_height], [0, 1, 0, 0])
            ground.add_component(_body(shape))
            scene.add_entity(ground)

        if c.background == "wall":
            mat = sapien.render.RenderMaterial(base_color=[1, 1, 1, 1], roughness=0.9,
                                               specular=0.0)
            mat.base_color_texture = self._texture("wall", background_texture(0))
            wall = sapien.Entity()
            wall.name = "wall"
            # 96 m x 36 m (the planar rig's 48 m wall, twice, side by side): it fills the view
            # up to about 75 deg of pan
            wall.add_component(_body(_quad(96.0, 36.0, mat, (2.0, 1.0))))
            wall.set_pose(_pose(R_FACING, np.array([12.0, 0.0, 0.0])))
            scene.add_entity(wall)

        self._build_pan_tilt(scene)
        self._build_target(scene)
        # the template camera: fixed at the origin looking along world +x (the rig at rest)
        self.template_cam = self._make_camera()
        tc = sapien.Entity()
        tc.name = "template_camera"
        tc.add_component(self.template_cam)
        scene.add_entity(tc)
        tc.set_pose(sapien.Pose())

    def _make_camera(self) -> sapien.render.RenderCameraComponent:
        c, i, s = self.cfg, self.intr, self.cfg.supersample
        cam = sapien.render.RenderCameraComponent(c.width * s, c.height * s, _shader_dir())
        # SAPIEN's principal point counts from the pixel edge, OpenCV's from the first pixel's
        # centre: +0.5 makes the rendered image follow the OpenCV intrinsics (measured). Pixel
        # edges scale with the supersampling factor, so area-averaging s x s blocks gives back
        # exactly these intrinsics.
        cam.set_perspective_parameters(c.near, c.far, i.fx * s, i.fy * s, (i.cx + 0.5) * s,
                                       (i.cy + 0.5) * s, 0.0)
        return cam

    def _build_pan_tilt(self, scene: sapien.Scene) -> None:
        c = self.cfg
        grey = sapien.render.RenderMaterial(base_color=[0.25, 0.25, 0.28, 1], roughness=0.5)
        dark = sapien.render.RenderMaterial(base_color=[0.08, 0.08, 0.09, 1], roughness=0.4)
        steel = sapien.render.RenderMaterial(base_color=[0.6, 0.6, 0.62, 1], metallic=0.6,
                                             roughness=0.4)
        up = sapien.Pose([0, 0, 0], [0.7071068, 0, -0.7071068, 0])  # x -> z (cylinders)
        ab = scene.create_articulation_builder()
        base = ab.create_link_builder()
        base.set_name("base")
        post = (-0.17 - c.ground_height) / 2
        base.add_cylinder_visual(sapien.Pose([0, 0, c.ground_height + post], up.q), 0.03, post,
                                 steel)
        base.add_cylinder_visual(sapien.Pose([0, 0, -0.175], up.q), 0.06, 0.01, grey)
        base.set_mass_and_inertia(5.0, sapien.Pose(), [0.1, 0.1, 0.1])

        pan = ab.create_link_builder(base)
        pan.set_name("pan_link")
        pan.set_joint_name("pan")
        # a revolute joint turns about its joint frame's x axis: x -> world z
        pan.set_joint_properties("revolute", [[math.radians(c.joints.pan_min_deg),
                                               math.radians(c.joints.pan_max_deg)]],
                                 up, up, friction=c.joints.friction, damping=0.0)
        pan.add_cylinder_visual(sapien.Pose([0, 0, -0.155], up.q), 0.05, 0.01, grey)
        for s in (-1, 1):
            pan.add_box_visual(sapien.Pose([0, s * 0.07, -0.06]), [0.02, 0.01, 0.09], grey)
        pan.set_mass_and_inertia(1.0, sapien.Pose(), list(PAN_INERTIA))

        tilt = ab.create_link_builder(pan)
        tilt.set_name("tilt_link")
        tilt.set_joint_name("tilt")
        y = sapien.Pose([0, 0, 0], [0.7071068, 0, 0, 0.7071068])  # x -> pan link y
        tilt.set_joint_properties("revolute", [[math.radians(c.joints.tilt_min_deg),
                                                math.radians(c.joints.tilt_max_deg)]],
                                  y, y, friction=c.joints.friction, damping=0.0)
        tilt.add_box_visual(sapien.Pose([-0.075, 0, 0]), [0.05, 0.045, 0.035], dark)
        tilt.add_cylinder_visual(sapien.Pose([-0.015, 0, 0]), 0.022, 0.01, steel)
        axle = sapien.Pose([0, 0, 0], [0.7071068, 0, 0, 0.7071068])  # cylinder along y
        tilt.add_cylinder_visual(axle, 0.008, 0.065, steel)
        tilt.set_mass_and_inertia(0.5, sapien.Pose(), list(TILT_INERTIA))

        entities = ab.build_entities(fix_root_link=True)
        self.cam = self._make_camera()
        entities[2].add_component(self.cam)  # camera frame = tilt link frame (x forward)
        for e in entities:
            scene.add_entity(e)
        links = [e.find_component_by_type(sapien.physx.PhysxArticulationLinkComponent)
                 for e in entities]
        self.articulation = links[0].articulation
        self._tilt_entity = entities[2]
        self._rig_bodies = [b for e in entities
                            if (b := e.find_component_by_type(sapien.render.RenderBodyComponent))]
        for link in links[1:]:
            link.set_linear_damping(0.0)
            link.set_angular_damping(0.0)
        self._joints = self.articulation.get_active_joints()
        names = [j.name for j in self._joints]
        if names != ["pan", "tilt"]:
            raise RuntimeError(f"sapien rig: unexpected joint order {names}")
        jc = c.joints
        for j, d, f in zip(self._joints, jc.damping, jc.force_limit, strict=True):
            j.set_friction(jc.friction)
            j.set_drive_properties(0.0, d, f, "force")
            j.set_drive_velocity_target(0.0)

    def _build_target(self, scene: sapien.Scene) -> None:
        c = self.cfg
        w, h = c.target_size
        if c.target_material == "emissive":
            mat = sapien.render.RenderMaterial(base_color=[0, 0, 0, 1], specular=0.0,
                                               metallic=0.0, roughness=1.0)
            mat.emission_texture = self._texture("target", self.texture)
        else:
            mat = sapien.render.RenderMaterial(base_color=[1, 1, 1, 1], specular=0.2,
                                               roughness=0.8)
            mat.base_color_texture = self._texture("target", self.texture)
        half = max(c.board_thickness, 0.001) / 2  # the face is at z = 0, the board behind it
        b = scene.create_actor_builder()
        b.add_box_collision(sapien.Pose([0, 0, half + 0.0005]), [w / 2, h / 2, half])
        b.set_physx_body_type("kinematic")
        self.target = b.build_entity()
        self.target.name = "target"
        shapes: list[sapien.render.RenderShape] = [_quad(w, h, mat)]
        if c.board_thickness > 0:
            back = sapien.render.RenderMaterial(base_color=[0.85, 0.85, 0.85, 1], roughness=0.8)
            board = sapien.render.RenderShapeBox([w / 2, h / 2, c.board_thickness / 2], back)
            board.local_pose = sapien.Pose([0, 0, c.board_thickness / 2 + 0.0005])
            shapes.append(board)
        self.target.add_component(_body(*shapes))
        self._target_body = self.target.find_component_by_type(
            sapien.physx.PhysxRigidDynamicComponent)
        p, R = c.trajectory.pose(0.0)
        self.target.set_pose(_pose(R, p))
        scene.add_entity(self.target)

    # world ----------------------------------------------------------------------------
    def _step(self, dt: float) -> None:
        """One PhysX step: pending commands to the drives, the target to its pose at the
        step's end (a kinematic target, so contacts see it move)."""
        cmd, q = self.joints._take()
        if q is not None:
            self.articulation.set_qpos(q.astype(np.float32))
            self.articulation.set_qvel(np.zeros(2, np.float32))
        if cmd is not None:
            for j, v in zip(self._joints, cmd, strict=True):
                j.set_drive_velocity_target(float(v))
        p, R = self.cfg.trajectory.pose(self.t + dt)
        self._target_body.set_kinematic_target(_pose(R, p))
        if dt != self.scene.timestep:
            self.scene.set_timestep(dt)
        self.scene.step()
        self.physics_steps += 1

    def _stepped(self) -> None:
        if self.scene.timestep != self.cfg.physics_dt:
            self.scene.set_timestep(self.cfg.physics_dt)
        self._read_state()

    def _read_state(self) -> None:
        q = self.articulation.get_qpos()
        qd = self.articulation.get_qvel()
        self.joints._publish(JointState(float(q[0]), float(q[1]), float(qd[0]), float(qd[1]),
                                        self._stamp_ns))

    def camera_pose(self) -> tuple[FloatArray, FloatArray]:
        """(R_world_cam, p_world_cam) of the OpenCV camera frame, from the simulated link."""
        T = self.cam.get_global_pose().to_transformation_matrix().astype(np.float64)
        return T[:3, :3] @ CV_IN_SAPIEN, T[:3, 3]

    def truth(self) -> GroundTruth:
        R_wc, p_wc = self.camera_pose()
        p, R_wt = self.target_pose_world()
        return self.truth_for(R_wc.T @ R_wt, R_wc.T @ (p - p_wc))

    def _picture(self, cam: sapien.render.RenderCameraComponent) -> NDArray[np.uint8]:
        t0 = time.perf_counter()
        self.scene.update_render()
        cam.take_picture()
        rgba = cam.get_picture("Color")
        img = cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)
        if self.cfg.supersample > 1:
            img = cv2.resize(img, (self.cfg.width, self.cfg.height),
                             interpolation=cv2.INTER_AREA)
        self.render_ms = (time.perf_counter() - t0) * 1e3
        return img

    def capture(self) -> Frame:
        """Render the camera's view at the rig's current time, with its ground truth."""
        if not hasattr(self, "scene"):
            self.configure()
        return self._frame(self._picture(self.cam), self.truth())

    def template_view(self) -> TemplateView:
        """The target head-on at ``z0`` on the optical axis of the camera at rest, rendered by
        a second camera fixed at the origin with the pan-tilt hidden; the world is restored."""
        if not hasattr(self, "scene"):
            self.configure()
        c = self.cfg
        saved = self.target.get_pose()
        self.target.set_pose(_pose(R_FACING, np.array([c.z0, 0.0, 0.0])))
        vis = [b.visibility for b in self._rig_bodies]
        for b in self._rig_bodies:
            b.visibility = 0.0
        try:
            img = self._picture(self.template_cam)
        finally:
            for b, v in zip(self._rig_bodies, vis, strict=True):
                b.visibility = v
            self.target.set_pose(saved)
        return TemplateView(img, self.template_corners.copy(), self.intr, c.z0)


def _body(*shapes: sapien.render.RenderShape) -> sapien.render.RenderBodyComponent:
    body = sapien.render.RenderBodyComponent()
    for s in shapes:
        body.attach(s)
    return body


class SapienCamera(SimCamera):
    """The rig's camera; its statistics are the renderer's."""

    rig: SapienRig

    def stats(self) -> dict[str, Any]:
        return self.rig.stats()
