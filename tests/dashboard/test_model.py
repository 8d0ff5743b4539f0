"""The dashboard's robot and scene geometry: FK placement, sole polygon, panels."""

from __future__ import annotations

import numpy as np
import pytest

from hal.sim.scene import SceneConfig
from shs_runtime.dashboard.model import DisplayModel, convex_hull_2d, scene_panels


@pytest.fixture(scope="module")
def model(desc):  # type: ignore[no-untyped-def]
    return DisplayModel(desc)


def test_the_robot_stands_on_its_soles_at_the_offset(model, desc):
    q = desc.keyframe_q()
    offset = np.array([0.3, -0.2, 0.0])
    pose = model.pose(q, np.array([1.0, 0.0, 0.0, 0.0]), offset)
    np.testing.assert_allclose(pose.feet_mid, offset, atol=1e-9)
    assert len(pose.link_pos) == len(desc.bodies) == len(model.links)
    np.testing.assert_allclose(np.linalg.norm(pose.link_quat_xyzw, axis=1), 1.0, atol=1e-9)
    assert 0.6 < pose.link_pos[0][2] < 0.85  # pelvis height standing
    hull = convex_hull_2d(np.vstack([pose.soles["left"], pose.soles["right"]]))
    assert np.allclose(hull[0], hull[-1])
    lo, hi = hull.min(axis=0), hull.max(axis=0)
    assert lo[0] < pose.com[0] < hi[0] and lo[1] < pose.com[1] < hi[1]  # standing: CoM over the feet
    assert hi[0] - lo[0] == pytest.approx(0.19, abs=0.02)  # the G1 sole is ~0.19 m long


def test_the_pelvis_heading_follows_the_imu(model, desc):
    yaw = 0.7
    quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    pose = model.pose(desc.keyframe_q(), quat, np.zeros(3))
    assert pose.pelvis_yaw == pytest.approx(yaw, abs=1e-6)


def test_panels_are_the_sim_scene_boxes():
    scene = SceneConfig()
    panels = {p.name: p for p in scene_panels(scene)}
    task = panels["task"]
    np.testing.assert_allclose(task.normal, scene.task_surface.unit_normal())
    np.testing.assert_allclose(task.face_center, scene.task_surface.center)
    np.testing.assert_allclose(task.center, np.asarray(scene.task_surface.center) - task.normal * 0.025)
    assert task.corners.shape == (4, 3) and np.allclose((task.corners - task.face_center) @ task.normal, 0.0)


def test_convex_hull_of_a_square_with_inner_points():
    pts = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.2, 0.7]], dtype=float)
    hull = convex_hull_2d(pts)
    assert len(hull) == 5 and {tuple(p) for p in hull[:-1]} == {(0, 0), (1, 0), (1, 1), (0, 1)}
