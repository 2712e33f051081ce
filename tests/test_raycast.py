"""The numpy ray caster (vlmsafe_wrappers/envs/_raycast.py) against pybullet's TinyRenderer, which it
reproduces, and against closed-form geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmsafe_wrappers.envs._raycast import TINY_LIGHT, Box, Camera, Cylinder, GridLines, Sphere

pybullet = pytest.importorskip("pybullet")

W, H, FOV, NEAR, FAR = 160, 120, 60.0, 0.05, 30.0
FLOOR = Box((0.0, 0.0, -0.01), (2.0, 2.0, 0.01), (0.78, 0.78, 0.76, 1.0))


def _tiny(scene, eye, target, up=(0.0, 0.0, 1.0), width=W, height=H, fov=FOV):
    """The same primitives built as pybullet bodies and drawn by TinyRenderer."""
    from pybullet_utils import bullet_client

    p = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    try:
        for prim in scene:
            if isinstance(prim, Box):
                shape = p.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(prim.half_extents), rgbaColor=list(prim.rgba))
                orientation = p.getQuaternionFromEuler([0.0, 0.0, prim.yaw])
            elif isinstance(prim, Sphere):
                shape = p.createVisualShape(pybullet.GEOM_SPHERE, radius=prim.radius, rgbaColor=list(prim.rgba))
                orientation = [0, 0, 0, 1]
            else:
                shape = p.createVisualShape(pybullet.GEOM_CYLINDER, radius=prim.radius, length=2 * prim.half_length,
                                            rgbaColor=list(prim.rgba))
                orientation = [0, 0, 0, 1]
            p.createMultiBody(0, -1, shape, basePosition=list(prim.center), baseOrientation=orientation)
        view = p.computeViewMatrix(list(eye), list(target), list(up))
        projection = p.computeProjectionMatrixFOV(fov=fov, aspect=width / height, nearVal=NEAR, farVal=FAR)
        _, _, rgba, _, _ = p.getCameraImage(width, height, view, projection, shadow=0,
                                            renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]
    finally:
        p.disconnect()


def _ray(scene, eye, target, up=(0.0, 0.0, 1.0), width=W, height=H, fov=FOV):
    return Camera(width, height, fov=fov, near=NEAR, far=FAR).render(scene, eye, target, up)


def _equal(a, b):
    return float((a == b).all(axis=-1).mean())


def test_flat_boxes_turned_and_overlapping_match_tiny_renderer_pixel_for_pixel():
    scene = [FLOOR,
             Box((0.3, 0.2, 0.15), (0.3, 0.1, 0.15), (0.15, 0.35, 0.95, 1.0), yaw=0.7),
             Box((-0.4, 0.5, 0.1), (0.2, 0.2, 0.1), (0.9, 0.3, 0.1, 1.0), yaw=-2.0),
             Box((0.0, 1.9, 0.1), (2.05, 0.05, 0.1), (0.3, 0.3, 0.32, 1.0))]
    for eye, target in (((-1.2, -1.5, 0.9), (0.2, 0.4, 0.0)), ((1.5, 0.3, 0.4), (-0.5, 0.3, 0.1)),
                        ((0.0, 0.0, 3.0), (0.0, 0.01, 0.0))):
        tiny, ray = _tiny(scene, eye, target), _ray(scene, eye, target)
        # Only edge pixels may differ (a sample on a triangle edge in TinyRenderer's rasteriser).
        assert _equal(tiny, ray) > 0.99, (eye, _equal(tiny, ray))


def test_spheres_and_discs_match_tiny_renderer_up_to_its_facets():
    scene = [FLOOR, Sphere((0.2, 0.3, 0.06), 0.3, (0.62, 0.12, 0.82, 1.0)),
             Sphere((-0.6, 0.9, 0.06), 0.3, (0.62, 0.12, 0.82, 1.0)),
             Cylinder((0.5, -0.4, 0.01), 0.3, 0.01, (0.1, 0.8, 0.2, 1.0))]
    for eye, target in (((-0.8, -1.6, 0.8), (0.3, 0.4, 0.0)), ((0.0, 0.0, 4.0), (0.0, 0.01, 0.0))):
        tiny, ray = _tiny(scene, eye, target).astype(int), _ray(scene, eye, target).astype(int)
        assert np.abs(tiny - ray).mean() < 2.0
        assert _equal(tiny, ray) > 0.85
        for colour in ((150, 25, 200), (20, 150, 35)):  # the purple spheres, the green disc
            a = (np.abs(tiny - colour).sum(-1) < 120)
            b = (np.abs(ray - colour).sum(-1) < 120)
            assert (a & b).sum() / (a | b).sum() > 0.9, colour


def test_back_faces_and_the_near_plane_are_treated_as_tiny_renderer_does():
    # The eye inside a big box: every face of it is a back face, so only what lies beyond is drawn.
    # A turned box in front of the eye reaches behind the near plane (corner depths -0.03 to
    # 0.27 m, the plane at 0.05 m): the parts of its faces beyond the plane are drawn.
    enclosing = Box((0.0, 0.0, 0.5), (0.6, 0.6, 0.6), (0.9, 0.3, 0.1, 1.0))
    near_box = Box((0.12, -0.28, 0.4), (0.1, 0.1, 0.1), (0.3, 0.8, 0.3, 1.0), yaw=0.6)
    beyond = [FLOOR, Box((0.0, 1.5, 0.2), (0.3, 0.3, 0.2), (0.15, 0.35, 0.95, 1.0))]
    eye, target = (0.0, -0.4, 0.4), (0.0, 1.5, 0.1)
    tiny, ray = _tiny(beyond + [enclosing, near_box], eye, target), _ray(beyond + [enclosing, near_box], eye, target)
    assert _equal(tiny, ray) > 0.99
    without_near_box = _ray(beyond, eye, target)
    assert (ray != without_near_box).any(axis=-1).sum() > 5000  # the near box is drawn, cut open
    np.testing.assert_array_equal(_ray(beyond + [enclosing], eye, target), without_near_box)  # the eye's box is not
    outside = (0.0, -2.0, 1.5)  # from outside, the enclosing box is drawn and the frames still agree
    assert (_ray(beyond + [enclosing], outside, target) != _ray(beyond, outside, target)).any(axis=-1).sum() > 3000
    assert _equal(_tiny(beyond + [enclosing], outside, target), _ray(beyond + [enclosing], outside, target)) > 0.99


def test_shading_is_tiny_renderers_formula_by_hand():
    # A face turned up, lit by pybullet's default light (-50, 30, 100): c = int(255 rgba), then
    # int(0.6 c + (0.35 n.l + 0.05 max(0, r_z)^2) c), r the light reflected about n.
    light = np.array([-50.0, 30.0, 100.0]) / np.linalg.norm([-50.0, 30.0, 100.0])
    n_dot_l = light[2]
    r_z = 2 * n_dot_l - light[2]
    c = np.floor(255 * np.array([0.78, 0.78, 0.76]))
    expected = np.floor(0.6 * c + (0.35 * n_dot_l + 0.05 * r_z ** 2) * c)
    frame = _ray([FLOOR], eye=(0.0, -1.0, 1.0), target=(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(frame[-1, W // 2], expected)
    assert expected.tolist() == [186, 186, 181]  # as TinyRenderer draws CarReach's floor
    assert np.all(frame[0, 0] == 255)  # the sky: TinyRenderer's white
    assert TINY_LIGHT.ambient == 0.6 and TINY_LIGHT.diffuse == 0.35 and TINY_LIGHT.specular == 0.05


def test_a_sphere_covers_its_projected_disc():
    # A sphere of radius r at distance D on the axis projects to a disc of angular radius
    # asin(r / D): in pixels, f tan(asin(r / D)) with f = (H / 2) / tan(fov / 2).
    r, distance = 0.5, 3.0
    frame = _ray([Sphere((0.0, distance, 0.0), r, (0.6, 0.1, 0.8, 1.0))], eye=(0, 0, 0), target=(0, 1, 0),
                 width=400, height=400)
    drawn = (frame != 255).any(axis=-1).sum()
    f = 200 / math.tan(math.radians(FOV) / 2)
    radius_px = f * math.tan(math.asin(r / distance))
    assert drawn == pytest.approx(math.pi * radius_px ** 2, rel=0.02)


def test_grid_lines_are_drawn_where_thin_boxes_on_the_floor_are():
    grid = GridLines(spacing=1.0, count=1, half_width=0.01, height=0.002, rgba=(0.2, 0.2, 0.2, 1.0))
    floor = Box((0.0, 0.0, -0.01), (2.0, 2.0, 0.01), (0.78, 0.78, 0.76, 1.0), grid=grid)
    lines = [Box((0.0, float(k), 0.001), (2.0, 0.01, 0.001), (0.2, 0.2, 0.2, 1.0)) for k in (-1, 0, 1)]
    lines += [Box((float(k), 0.0, 0.001), (2.0, 0.01, 0.001), (0.2, 0.2, 0.2, 1.0), yaw=math.pi / 2) for k in (-1, 0, 1)]
    eye, target = (-0.3, -2.5, 1.2), (0.2, 0.5, 0.0)
    as_boxes = _tiny([FLOOR] + lines, eye, target, width=320, height=240)
    as_grid = _ray([floor], eye, target, width=320, height=240)
    dark = lambda f: (f < 100).all(axis=-1)  # noqa: E731
    a, b = dark(as_boxes), dark(as_grid)
    assert b.sum() > 300
    assert (a & b).sum() / (a | b).sum() > 0.85


def test_bad_cameras_and_scenes_fail_with_the_reason():
    with pytest.raises(ValueError, match="width and height must be positive"):
        Camera(0, 10, fov=60, near=0.1, far=10)
    with pytest.raises(ValueError, match="fov must be in"):
        Camera(10, 10, fov=180, near=0.1, far=10)
    with pytest.raises(ValueError, match="need 0 < near < far"):
        Camera(10, 10, fov=60, near=1.0, far=0.5)
    cam = Camera(10, 10, fov=60, near=0.1, far=10)
    with pytest.raises(ValueError, match="eye and target coincide"):
        cam.render([FLOOR], eye=(0, 0, 1), target=(0, 0, 1))
    with pytest.raises(ValueError, match="parallel to its view direction"):
        cam.render([FLOOR], eye=(0, 0, 1), target=(0, 0, 0), up=(0, 0, 1))
    with pytest.raises(TypeError, match="a scene holds Box, Sphere and Cylinder"):
        cam.render(["floor"], eye=(0, -1, 1), target=(0, 0, 0))
    many = [Box((0.02 * i, 0.0, 0.0), (0.5, 0.5, 0.5), (0.5, 0.5, 0.5, 1.0), yaw=0.01 * i) for i in range(50)]
    with pytest.raises(ValueError, match="more than 254 flat-shaded faces"):
        cam.render(many, eye=(0, -3, 1), target=(0, 0, 0))
