"""Optional user-supplied visual meshes: visual only, never changing the physics."""

from __future__ import annotations

import struct

import mujoco
import numpy as np
import pytest

from hal.errors import ConfigError
from hal.robot.mujoco_model import build_robot_spec
from hal.sim.scene import SceneConfig, build_scene


def _write_cube_stl(path, half=0.03):
    """A binary STL cube (MuJoCo reads binary STL only)."""
    v = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)], dtype=np.float32)
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1)]
    faces += [(2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    data = bytearray(b"\0" * 80) + struct.pack("<I", len(faces))
    for f in faces:
        data += struct.pack("<12fH", 0.0, 0.0, 0.0, *v[f[0]], *v[f[1]], *v[f[2]], 0)
    path.write_bytes(bytes(data))


def test_meshes_are_visual_only(desc, tmp_path):
    _write_cube_stl(tmp_path / "pelvis.stl")
    plain = build_robot_spec(desc).compile()
    with_mesh = build_robot_spec(desc, mesh_dir=tmp_path).compile()
    g = mujoco.mj_name2id(with_mesh, mujoco.mjtObj.mjOBJ_GEOM, "pelvis_visual")
    assert g >= 0 and with_mesh.geom_contype[g] == 0 and with_mesh.geom_conaffinity[g] == 0
    np.testing.assert_allclose(with_mesh.body_mass, plain.body_mass)
    np.testing.assert_allclose(with_mesh.body_inertia, plain.body_inertia)
    scene = build_scene(desc, SceneConfig(mesh_dir=str(tmp_path))).compile()
    assert mujoco.mj_name2id(scene, mujoco.mjtObj.mjOBJ_GEOM, "pelvis_visual") >= 0


def test_empty_or_missing_mesh_dir_is_refused(desc, tmp_path):
    with pytest.raises(ConfigError, match=r"no visual mesh found.*pelvis\.stl"):
        build_robot_spec(desc, mesh_dir=tmp_path)
    with pytest.raises(ConfigError, match="does not exist"):
        build_robot_spec(desc, mesh_dir=tmp_path / "nope")
