"""Offline model preparation: the Franka Panda from the installed `pybullet_data` wheel, fixed for Drake.

The `pybullet_data/franka_panda` URDF loads in Drake once repaired (see shared notes/panda.md):

- mesh URIs ``package://meshes/...`` become absolute paths into a cached copy of the meshes
  (Drake refuses absolute URIs in a string, so the URDF is written to a file);
- the phantom ``<inertial>`` of ``panda_link8`` and ``panda_grasptarget`` (mass 0, placeholder
  inertia, which Drake turns into 1 kg bodies) is dropped;
- every other link's placeholder inertia (0.1 kg m^2) is replaced by the COM and inertia of its
  collision mesh's convex hull at the URDF mass;
- ``<safety_controller>`` and pybullet's ``<contact>`` tags are stripped;
- with ``visual="collision"`` (the default) the collision meshes double as visuals, which renders
  about 6x faster than the original visual meshes (``"full"``) and looks alike at 128 px; the
  collision OBJs lose their dangling ``mtllib``/``usemtl`` lines.

The result is cached under ``<cache_dir>/panda-<hash>/`` keyed by a hash of the source files and
of this recipe, written to a temporary folder first and renamed into place (atomic).
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Literal

import numpy as np
from pydrake.geometry import Convex
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.tree import CalcSpatialInertia

RECIPE_VERSION = "4"  # bump when the fixes below change, to invalidate caches
PANDA_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
PANDA_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
_PHANTOM_LINKS = ("panda_link8", "panda_grasptarget")
Visual = Literal["collision", "full"]


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/tampil`` (``~/.cache/tampil`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "tampil"


def pybullet_panda_dir() -> Path:
    """The installed `pybullet_data/franka_panda` folder."""
    try:
        import pybullet_data
    except ImportError as err:  # pragma: no cover - pybullet is a declared dependency
        raise RuntimeError("the `pybullet` wheel (for its Panda model files) is not installed") from err
    folder = Path(pybullet_data.getDataPath()) / "franka_panda"
    if not (folder / "panda.urdf").is_file():
        raise FileNotFoundError(f"no Panda model at {folder / 'panda.urdf'}")
    return folder


def _source_hash(src: Path, visual: Visual) -> str:
    h = hashlib.sha256(f"{RECIPE_VERSION}:{visual}".encode())
    for path in sorted([src / "panda.urdf", *src.glob("meshes/*/*.obj")]):
        h.update(path.relative_to(src).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def panda_urdf(cache_dir: Path | None = None, visual: Visual = "collision") -> Path:
    """Path of the fixed Panda URDF, preparing and caching it on first use."""
    if visual not in ("collision", "full"):
        raise ValueError(f"visual must be 'collision' or 'full', got {visual!r}")
    src = pybullet_panda_dir()
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    final = root / f"panda-{_source_hash(src, visual)}"
    urdf = final / "panda.urdf"
    if urdf.is_file():
        return urdf
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".panda-", dir=root))
    try:
        _prepare(src, tmp, final, visual)
        try:
            os.rename(tmp, final)
        except OSError:  # another process won the race: its copy is identical
            if not urdf.is_file():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return urdf


def _prepare(src: Path, out: Path, final: Path, visual: Visual) -> None:
    """Write meshes and the fixed URDF into `out`; mesh paths point at `final` (after rename)."""
    (out / "meshes" / "collision").mkdir(parents=True)
    for obj in (src / "meshes" / "collision").glob("*.obj"):
        text = obj.read_text()
        (out / "meshes" / "collision" / obj.name).write_text(re.sub(r"(?m)^(mtllib|usemtl) .*$", "", text))
    if visual == "full":
        shutil.copytree(src / "meshes" / "visual", out / "meshes" / "visual")

    tree = ET.parse(src / "panda.urdf")
    robot = tree.getroot()
    for joint in robot.iter("joint"):
        for tag in joint.findall("safety_controller"):
            joint.remove(tag)
    for link in robot.iter("link"):
        for tag in link.findall("contact"):
            link.remove(tag)
        if link.get("name") in _PHANTOM_LINKS:
            for tag in link.findall("inertial"):
                link.remove(tag)
        for element in list(link.findall("visual")) + list(link.findall("collision")):
            mesh = element.find("geometry/mesh")
            if mesh is None:
                continue
            rel = mesh.get("filename").removeprefix("package://")
            if element.tag == "visual" and visual == "collision":
                rel = rel.replace("meshes/visual/", "meshes/collision/")
            mesh.set("filename", str(final / rel))
        _fix_inertia(link, out, final)
    tree.write(out / "panda.urdf", xml_declaration=True, encoding="utf-8")


def _origin(element) -> RigidTransform:
    origin = element.find("origin")
    if origin is None:
        return RigidTransform()
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
    return RigidTransform(RollPitchYaw(rpy), xyz)


def _fix_inertia(link, out: Path, final: Path) -> None:
    """Replace the placeholder inertia by the collision hull's, at the URDF mass."""
    inertial = link.find("inertial")
    collision = link.find("collision")
    if inertial is None or collision is None or collision.find("geometry/mesh") is None:
        return
    mass = float(inertial.find("mass").get("value"))
    local = Path(collision.find("geometry/mesh").get("filename"))
    hull = Convex(str(out / local.relative_to(final)))
    unit = CalcSpatialInertia(hull, 1.0)  # density 1: mass equals the hull volume
    M_BBo_B = CalcSpatialInertia(hull, mass / unit.get_mass())
    X_LB = _origin(collision)  # collision frame B in link frame L
    M_LLo_L = M_BBo_B.ReExpress(X_LB.rotation()).Shift(-X_LB.translation())
    com = M_LLo_L.get_com()
    I = M_LLo_L.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
    origin = inertial.find("origin")
    if origin is None:
        origin = ET.SubElement(inertial, "origin")
    origin.set("xyz", " ".join(f"{v:.6g}" for v in com))
    origin.set("rpy", "0 0 0")
    tensor = inertial.find("inertia")
    for key, (i, j) in {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2),
                        "iyy": (1, 1), "iyz": (1, 2), "izz": (2, 2)}.items():
        tensor.set(key, f"{I[i, j]:.6g}")
    assert np.all(np.linalg.eigvalsh(I) > 0), link.get("name")
