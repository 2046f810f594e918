"""SAPIEN rig: the scene builds, frames render what the ground truth says, the joints follow
rate commands with the project's sign convention and stop at their limits, and a short closed
loop keeps the target in view. Rendering runs on lavapipe on CPU-only machines (CI)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from dvs_hw_sapien_rig.rig import SapienConfig, SapienRig

from dvs_hw import registry
from dvs_hw.kinematics import PanTiltKinematics
from dvs_hw.types import Frame, JointRates

pytestmark = pytest.mark.sapien

STATIC = {"type": "static", "position": [3.0, 0.0, 0.0]}


@pytest.fixture
def make_rig() -> Iterator[Callable[..., SapienRig]]:
    rigs: list[SapienRig] = []

    def make(**kw: object) -> SapienRig:
        kw.setdefault("width", 160)
        kw.setdefault("height", 120)
        rig = SapienRig(SapienConfig.model_validate(kw))
        rig.configure()
        rig.advance_to(0.0)  # the first call fixes the clock's origin
        rigs.append(rig)
        return rig

    yield make
    for r in rigs:
        r.close()


def target_mask(img: np.ndarray) -> np.ndarray:
    """The default target's pixels: its one orange hue (the wall and ground have none)."""
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    return ((hsv[..., 0] >= 3) & (hsv[..., 0] <= 25) & (hsv[..., 1] >= 120)).astype(np.uint8)


def measured_centroid(frame: Frame) -> tuple[float, float, float]:
    """(x_c, y_c, area) of the target's pixels, relative to the principal point."""
    m = target_mask(frame.image)
    ys, xs = np.nonzero(m)
    assert len(xs) > 20, "target not visible in the rendered frame"
    i = frame.intrinsics
    return float(xs.mean() - i.cx), float(ys.mean() - i.cy), float(len(xs))


def test_registered_and_builds(make_rig: Callable[..., SapienRig]) -> None:
    assert registry.load("rig", "sapien") is SapienRig
    rig = make_rig(joints={"pan_min_deg": -100, "pan_max_deg": 90, "tilt_min_deg": -40,
                           "tilt_max_deg": 50})
    lim = rig.actuator().limits
    assert lim.pan_min == pytest.approx(math.radians(-100))
    assert lim.pan_max == pytest.approx(math.radians(90))
    assert lim.tilt_min == pytest.approx(math.radians(-40))
    assert lim.tilt_max == pytest.approx(math.radians(50))
    assert [j.name for j in rig.articulation.get_active_joints()] == ["pan", "tilt"]
    q = rig.articulation.get_qlimits()
    assert np.allclose(q, [[lim.pan_min, lim.pan_max], [lim.tilt_min, lim.tilt_max]], atol=1e-6)
    # camera at rest: OpenCV axes with the optical axis along world +x, as the kinematics says
    R_wc, p = rig.camera_pose()
    assert np.allclose(R_wc, PanTiltKinematics().camera_rotation(0.0, 0.0), atol=1e-6)
    assert np.allclose(p, 0.0, atol=1e-6)
    # SAPIEN's own extrinsic matrix (world -> OpenCV camera) agrees
    assert np.allclose(rig.cam.get_extrinsic_matrix()[:3, :3], R_wc.T, atol=1e-6)


def test_frame_renders_target_where_truth_says(make_rig: Callable[..., SapienRig]) -> None:
    """A real picture: uint8 BGR, the target's pixels centred on the true image centroid."""
    rig = make_rig(width=320, height=240, trajectory={
        "type": "static", "position": [2.5, 0.4, -0.2], "yaw_deg": 25.0})
    rig.advance_to(0.25)
    cam = rig.camera()
    cam.activate()
    f = cam.read()
    assert f.image.shape == (240, 320, 3) and f.image.dtype == np.uint8
    assert f.stamp_ns == 250_000_000 and f.seq == 1
    gt = f.truth
    assert gt is not None and gt.visible
    assert gt.centroid[0] < -20 and gt.centroid[1] > 10  # left (y > 0 world) and below
    assert gt.depth == pytest.approx(2.5, abs=1e-6)
    assert gt.alpha == pytest.approx((3.0 / 2.5) ** 2)
    x, y, area = measured_centroid(f)
    assert x == pytest.approx(gt.centroid[0], abs=0.5)
    assert y == pytest.approx(gt.centroid[1], abs=0.5)
    assert area / (gt.alpha_raw * rig.target_model.A0) == pytest.approx(1.0, abs=0.05)
    # the scene is rendered around it: wall above the horizon, ground below, no orange there
    outside = target_mask(f.image) == 0
    assert outside.sum() > 0.9 * f.image.shape[0] * f.image.shape[1]
    assert f.image[outside].std() > 5  # textured background, not a flat clear colour


def test_supersampled_frame_keeps_the_intrinsics_and_smooths_the_edges(
        make_rig: Callable[..., SapienRig]) -> None:
    """supersample: 3 renders 3x larger and area-averages down: the same geometry (the
    target's centroid where the truth says), fractional coverage along its outline."""
    traj = {"type": "static", "position": [2.5, 0.4, -0.2], "yaw_deg": 25.0}
    plain = make_rig(width=320, height=240, trajectory=traj).capture()
    fine = make_rig(width=320, height=240, trajectory=traj, supersample=3).capture()
    assert fine.image.shape == plain.image.shape == (240, 320, 3)
    assert fine.intrinsics == plain.intrinsics
    gt = fine.truth
    assert gt is not None
    x, y, _ = measured_centroid(fine)
    assert x == pytest.approx(gt.centroid[0], abs=0.3)
    assert y == pytest.approx(gt.centroid[1], abs=0.3)

    # it is the 3x render area-averaged: a 960x720 camera with the same field of view
    big = make_rig(width=960, height=720, trajectory=traj).capture().image
    down = cv2.resize(big, (320, 240), interpolation=cv2.INTER_AREA)
    diff = np.abs(fine.image.astype(int) - down.astype(int))
    assert diff.mean() < 1.0
    # and not the plain render: the outline is blended, not stair-stepped
    assert np.abs(plain.image.astype(int) - down.astype(int)).mean() > diff.mean()


def test_template_view_head_on_at_z0(make_rig: Callable[..., SapienRig]) -> None:
    rig = make_rig(z0=2.0, trajectory={"type": "static", "position": [4.0, 0.5, 0.0]})
    before = rig.capture()
    tv = rig.template_view()
    assert tv.z0 == 2.0
    m = target_mask(tv.image)
    ys, xs = np.nonzero(m)
    # corners: the 0.5 m board at 2 m, centred on the principal point
    half = 0.25 * tv.intrinsics.fx / 2.0
    c = tv.corners
    assert np.allclose(c.mean(0), [tv.intrinsics.cx, tv.intrinsics.cy], atol=1e-9)
    assert c[1, 0] - c[0, 0] == pytest.approx(2 * half)
    assert xs.min() >= c[0, 0] - 1 and xs.max() <= c[1, 0] + 1
    assert xs.mean() == pytest.approx(tv.intrinsics.cx, abs=0.3)
    assert ys.mean() == pytest.approx(tv.intrinsics.cy, abs=0.3)
    after = rig.capture()  # the world is restored
    assert np.array_equal(before.image, after.image)


def test_pan_and_tilt_rates_turn_the_camera_the_right_way(
        make_rig: Callable[..., SapienRig]) -> None:
    """Positive pan turns the optical axis left, so a target ahead moves right in the image;
    positive tilt turns it down, so the target moves up."""
    rig = make_rig(trajectory=STATIC)
    act = rig.actuator()
    act.activate()
    x0, y0, _ = measured_centroid(rig.capture())
    act.command(JointRates(0.3, 0.0))
    rig.advance_to(0.4)
    st = act.state()
    assert st.pan == pytest.approx(0.3 * 0.4 - 0.3 * 0.02, abs=0.01)  # 20 ms drive lag
    assert st.pan_rate == pytest.approx(0.3, rel=0.01)
    assert abs(st.tilt) < 1e-3
    f = rig.capture()
    x1, y1, _ = measured_centroid(f)
    assert x1 > x0 + 10 and abs(y1 - y0) < 1.0
    assert x1 == pytest.approx(f.truth.centroid[0], abs=0.5)
    assert f.truth.centroid[0] == pytest.approx(f.intrinsics.fx * math.tan(st.pan), rel=0.02)
    act.command(JointRates(0.0, 0.25))
    rig.advance_to(0.8)
    f = rig.capture()
    _, y2, _ = measured_centroid(f)
    assert y2 < y1 - 8
    assert y2 == pytest.approx(f.truth.centroid[1], abs=0.5)
    # the simulated camera pose is the kinematic model's at the measured joint angles
    st = act.state()
    assert np.allclose(rig.camera_pose()[0], PanTiltKinematics().camera_rotation(st.pan, st.tilt),
                       atol=1e-5)


def test_joint_limits_hold(make_rig: Callable[..., SapienRig]) -> None:
    rig = make_rig(joints={"pan_min_deg": -20, "pan_max_deg": 30, "tilt_min_deg": -15,
                           "tilt_max_deg": 10})
    j = rig.joints
    j.command(JointRates(3.0, -3.0))
    worst = np.zeros(2)
    for k in range(1, 41):
        rig.advance_to(0.025 * k)
        st = j.state()
        worst = np.maximum(worst, [st.pan - math.radians(30), math.radians(-15) - st.tilt])
    st = j.state()
    assert worst.max() < math.radians(0.5)
    assert st.pan == pytest.approx(math.radians(30), abs=math.radians(0.5))
    assert st.tilt == pytest.approx(math.radians(-15), abs=math.radians(0.5))
    assert abs(st.pan_rate) < 0.05 and abs(st.tilt_rate) < 0.05
    j.command(JointRates(-3.0, 3.0))  # and back the other way to the other limits
    rig.advance_to(2.0)
    st = j.state()
    assert st.pan == pytest.approx(math.radians(-20), abs=math.radians(0.5))
    assert st.tilt == pytest.approx(math.radians(10), abs=math.radians(0.5))
    # commands beyond the rate limit are clipped
    j.command(JointRates(100.0, 0.0))
    assert j.commanded().pan == rig.cfg.joints.rate_max


def test_drive_lag_and_thread_safe_commands(make_rig: Callable[..., SapienRig]) -> None:
    """First-order lag I/damping (20 ms by default); commands from another thread (a serial
    emulator) land at the next physics step."""
    rig = make_rig(trajectory=STATIC)
    t = threading.Thread(target=rig.joints.command, args=(JointRates(0.0, 0.5),))
    t.start()
    t.join()
    rig.advance_to(0.02)
    r = rig.joints.state().tilt_rate
    assert 0.5 * (1 - math.exp(-1)) * 0.9 < r < 0.5 * (1 - math.exp(-1)) * 1.1
    rig.advance_to(0.2)
    assert rig.joints.state().tilt_rate == pytest.approx(0.5, rel=1e-3)
    assert rig.joints.state().stamp_ns == 200_000_000


def test_lifecycle_refuses_commands_before_activate(make_rig: Callable[..., SapienRig]) -> None:
    from dvs_hw.interfaces import LifecycleError

    rig = make_rig()
    act = rig.actuator()
    act.configure()
    with pytest.raises(LifecycleError):
        act.command(JointRates(0.1, 0.0))
    act.activate()
    act.command(JointRates(0.1, 0.0))
    act.deactivate()  # safe stop: zero rate
    assert rig.joints.commanded() == JointRates.zero()


def _sim_config(tmp_path: Path, duration: float, **over: object):
    from dvs_hw.config import load_config

    root = Path(__file__).resolve().parents[3]
    sets = [f"loop.duration_s={duration}", f"record.path={tmp_path / 'run.mcap'}",
            f"record.summary={tmp_path / 'run.json'}", f"record.snapshot_dir={tmp_path / 'snap'}",
            "loop.progress=false"] + [f"{k}={v}" for k, v in over.items()]
    return load_config(root / "configs" / "sim.yaml", sets)


def test_short_closed_loop_keeps_target_in_view(tmp_path: Path) -> None:
    """configs/sim.yaml for 3 s at 160x120: the threshold tracker never loses the target and
    the ground-truth centroid error stays bounded; snapshots and the record are written."""
    from dvs_hw.app import run_loop

    cfg = _sim_config(tmp_path, 3.0, **{"rig.width": 160, "rig.height": 120,
                                        "record.snapshots": 2})
    s = run_loop(cfg)
    assert s["exit"]["code"] == 0, s["exit"]
    assert s["ticks"] == 90 and s["tracking"]["lost"] == 0
    assert s["tracking"]["reference"] == "ground truth"
    assert s["tracking"]["centroid_error_px"]["max"] < 15.0  # 160 px wide image
    assert len(s["snapshots"]) == 2 and all(Path(p).is_file() for p in s["snapshots"])
    assert (tmp_path / "run.mcap").stat().st_size > 0


def test_real_time_mode_on_the_wall_clock(tmp_path: Path) -> None:
    """``loop.clock: wall``: the physics follows the wall clock (each tick steps it up to
    now), frames are stamped on it, and the loop keeps the target in view at 30 Hz."""
    from dvs_hw.app import run_loop

    cfg = _sim_config(tmp_path, 2.0, **{"rig.width": 160, "rig.height": 120,
                                        "loop.clock": "wall"})
    t0 = time.monotonic()
    s = run_loop(cfg)
    wall = time.monotonic() - t0
    assert s["exit"]["code"] == 0, s["exit"]
    assert s["clock"] == "wall" and wall >= 2.0  # real time, not faster
    assert s["ticks"] >= 20 and s["tracking"]["lost"] == 0  # 60 nominal; a loaded CPU renders fewer
    assert s["safety_events"].get("watchdog", 0) == 0
    assert s["tracking"]["centroid_error_px"]["max"] < 15.0
    assert 0 <= s["latency_ms"]["p50"] < 100  # stamps on the loop's (wall) clock


@pytest.mark.slow
def test_main_job_20s_depth_invariant(tmp_path: Path) -> None:
    """The whole main job: 20 s at 30 Hz, 320x240; bounded error at every depth."""
    from dvs_hw.app import run_loop

    s = run_loop(_sim_config(tmp_path, 20.0))
    assert s["exit"]["code"] == 0 and s["ticks"] == 600
    tr = s["tracking"]
    assert tr["lost"] == 0
    assert tr["centroid_error_px"]["max"] < 25.0
    assert s["alpha"]["max"] > 5.0 and s["alpha"]["min"] < 0.5  # 1 m and 5 m were both seen


@pytest.mark.slow
def test_closed_loop_is_deterministic(tmp_path: Path) -> None:
    from dvs_hw.app import run_loop

    a = run_loop(_sim_config(tmp_path / "a", 2.0, **{"rig.width": 160, "rig.height": 120}))
    b = run_loop(_sim_config(tmp_path / "b", 2.0, **{"rig.width": 160, "rig.height": 120}))
    assert a["tracking"]["centroid_error_px"] == b["tracking"]["centroid_error_px"]
    assert a["last_command"] == b["last_command"]


def test_textures_plain_png_and_lit(tmp_path: Path) -> None:
    """A plain colour and a PNG relative to the config file, emissive or lit by the scene."""
    from dvs_hw.context import BuildContext

    img = np.zeros((64, 64, 3), np.uint8)
    img[:, :32] = (255, 0, 0)  # left half blue, right half red (BGR)
    img[:, 32:] = (0, 0, 255)
    cv2.imwrite(str(tmp_path / "board.png"), img)
    for spec, material in (("board.png", "emissive"), ("plain:40,200,40", "lit")):
        rig = SapienRig(SapienConfig(width=160, height=120, texture=spec,
                                     target_material=material, trajectory=STATIC),
                        BuildContext(config_dir=tmp_path))
        try:
            f = rig.capture()
            u, v = (round(c) for c in np.asarray(f.truth.corners).mean(0))
            b, g, r = (int(x) for x in f.image[v, u - 6])
            b2, g2, r2 = (int(x) for x in f.image[v, u + 6])
            if material == "emissive":
                assert b > 200 and r < 40 and r2 > 200 and b2 < 40  # blue left, red right
            else:
                assert g > b + 40 and g > r + 40 and g2 > b2 + 40  # green, shaded
        finally:
            rig.close()


def test_setup_vulkan_is_a_fast_no_op_when_rendering_works() -> None:
    """tools/setup_vulkan.sh probes in a subprocess and changes nothing when SAPIEN renders
    (check-only mode, so a test never installs packages)."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[3]
    venv = Path(sys.executable).parent.parent
    out = subprocess.run(["bash", str(root / "tools" / "setup_vulkan.sh"), str(venv)],
                         capture_output=True, text=True, timeout=180,
                         env={**os.environ, "DVS_VULKAN_CHECK_ONLY": "1"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert "nothing to do" in out.stdout
