import numpy as np
import pytest

from dvs_hw.planar import PlanarConfig, PlanarRig
from dvs_hw.trackers.threshold import ThresholdConfig, ThresholdTracker
from dvs_hw.trajectory import Static


def setup(pos, background="wall", **tk):
    r = PlanarRig(PlanarConfig(trajectory=Static(position=pos), background=background))
    r.configure()
    cam = r.camera()
    cam.activate()
    t = ThresholdTracker(ThresholdConfig(**tk))
    t.initialize(r.template_view())
    t.activate()
    r.advance_to(0.0)
    return r, cam, t


@pytest.mark.parametrize("mode", ["hsv", "otsu"])
def test_centroid_and_area_ratio(mode):
    # Otsu needs a bimodal scene: the orange board on a plain wall
    _r, cam, t = setup((2.0, 0.2, 0.1), background="uniform" if mode == "otsu" else "wall",
                      mode=mode)
    f = cam.read()
    k = t.update(f)
    assert k.ok
    assert np.hypot(k.centroid[0] - f.truth.centroid[0],
                    k.centroid[1] - f.truth.centroid[1]) < (1.0 if mode == "hsv" else 2.5)
    assert k.alpha_raw == pytest.approx(f.truth.alpha_raw, rel=0.04 if mode == "hsv" else 0.08)
    assert k.alpha_rectified is None


def test_lost_when_target_vanishes():
    r, cam, t = setup((3.0, 0.0, 0.0))
    assert t.update(cam.read()).ok
    r.cfg.trajectory = Static(position=(3.0, 0.0, 10.0))  # far above the view
    k = t.update(cam.read())
    assert not k.ok and "vanished" in k.reason


def test_lost_when_target_leaves_the_image():
    r, cam, t = setup((3.0, 0.0, 0.0))
    r.cfg.trajectory = Static(position=(3.0, -1.6, 0.0))  # half out on the right
    f = cam.read()
    k = t.update(f)
    assert not k.ok and "leaving" in k.reason


def test_reacquires_after_loss():
    r, cam, t = setup((3.0, 0.0, 0.0))
    r.cfg.trajectory = Static(position=(3.0, 0.0, 10.0))
    assert not t.update(cam.read()).ok
    r.cfg.trajectory = Static(position=(3.0, 0.4, 0.0))
    k = t.update(cam.read())
    assert k.ok and k.centroid[0] < -10


def test_hsv_mode_refuses_grey_frames():
    _r, cam, t = setup((3.0, 0.0, 0.0))
    f = cam.read()
    f.image = f.gray()
    with pytest.raises(ValueError, match="mode: otsu"):
        t.update(f)


def test_update_refused_before_activate():
    from dvs_hw.interfaces import LifecycleError

    r, cam, _ = setup((3.0, 0.0, 0.0))
    t = ThresholdTracker()
    t.initialize(r.template_view())
    with pytest.raises(LifecycleError, match="activate"):
        t.update(cam.read())


def test_template_area_ignores_same_colour_objects_outside_the_region():
    import cv2

    r, _cam, _ = setup((3.0, 0.0, 0.0))
    tv = r.template_view()
    img = tv.image.copy()
    # a large orange patch elsewhere in the template view
    cv2.rectangle(img, (5, 5), (90, 90), tuple(int(x) for x in img[120, 160]), -1)
    tv.image = img
    t = ThresholdTracker()
    t.initialize(tv)
    from dvs_hw.geometry import polygon_area

    assert pytest.approx(polygon_area(tv.corners), rel=0.05) == t.A0


def test_config_checks():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="both hsv_low and hsv_high"):
        ThresholdConfig(hsv_low=(0, 0, 0))
    with pytest.raises(ValidationError, match="roi_scale"):
        ThresholdConfig(roi_scale=0.5)
    with pytest.raises(ValidationError, match="less than or equal to 89"):
        ThresholdConfig(hue_margin=90)
    ThresholdConfig(roi_scale=0)  # whole image every frame


def test_whole_image_search_mode():
    _r, cam, t = setup((3.0, 0.3, 0.0), roi_scale=0)
    f = cam.read()
    k = t.update(f)
    assert k.ok and abs(k.centroid[0] - f.truth.centroid[0]) < 1.0
