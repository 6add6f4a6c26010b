"""Demonstration episodes on disk: one HDF5 file per episode (schema in docs/dataset.md).

`write_episode(path, record)` writes an `EpisodeRecord` atomically (temporary name, fsync,
rename); `read_episode(path)` reads it back whole; `EpisodeFile(path)` reads lazily, one step at
a time (what the PyTorch datasets use). Every read error is a `DatasetError` naming the file
and the field.

Layout (T steps, N objects, A candidate atoms, K keypoints; every image dataset chunked one
frame per chunk, gzip + shuffle)::

    /                       attrs: format, schema_version, task, seed, attempt, success,
                            software (JSON), cameras, instances, objects, object_types,
                            atoms (candidate atom list), plan, scene (JSON), failures (JSON)
    /references/rgb         (N, S, S, 3) uint8  canonical view of each object, in `objects` order
    /cameras/<name>/rgb     (T, H, W, 3) uint8
    /cameras/<name>/depth   (T, H, W)    uint16 millimetres (0 = no return)
    /cameras/<name>/mask    (T, H, W)    int16 instance ids (k > 0 is instances[k-1])
    /cameras/<name>/K       (T, 3, 3)    float64 intrinsics
    /cameras/<name>/X_WC    (T, 4, 4)    float64 world-from-camera
    /robot/q, /robot/dq     (T, 7)       float64
    /robot/gripper          (T,)         float64 finger opening, m
    /robot/ee_pose          (T, 4, 4)    float64 world-from-grasp-frame
    /robot/time             (T,)         float64 simulation time, s
    /action/index           (T,)         int32 index into `plan` of the current action
    /action/text            (T,)         str   the current action, e.g. "(pick block1)"
    /keypoint/index         (T,)         int32 index into /keypoints of the next keypoint
    /keypoint/position      (T, 3)       float64 next keypoint (copied from /keypoints)
    /keypoint/quaternion    (T, 4)       float64 w, x, y, z
    /keypoint/gripper_open  (T,)         bool
    /keypoint/is_keypoint   (T,)         bool  this observation was taken at a keypoint
    /state/atoms            (T, A)       bool  truth of each candidate atom
    /objects/pose           (T, N, 4, 4) float64 world pose of each object's bounding-box centre
    /objects/half_extents   (T, N, 3)    float64 half sizes of each object's box (schema 2; for
                                         supervision and scoring only, never a model input)
    /keypoints/position     (K, 3), /keypoints/quaternion (K, 4), /keypoints/gripper_open (K,),
    /keypoints/action_index (K,)         the expert's keypoints in order, and their action
"""
from __future__ import annotations

import json
import os
import platform
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np

from planner.symbols import Action, Atom
from sim.cameras import CameraImage, Observation
from sim.keypoint import Keypoint

FORMAT = "tampil-episode"
SCHEMA_VERSION = 2
READABLE_SCHEMAS = (1, 2)
"""Schema 1 files (no /objects) still read: their steps have `poses` None, and
`EpisodeFile.object_poses` says to regenerate."""
_IMAGE = dict(compression="gzip", compression_opts=4, shuffle=True)


class DatasetError(RuntimeError):
    """An episode file is missing, corrupt, truncated or of another schema; names the file."""


@dataclass(frozen=True)
class Step:
    """One annotated observation of a demonstration."""

    observation: Observation
    action_index: int          # index into EpisodeRecord.plan of the action being executed
    keypoint_index: int        # index into EpisodeRecord.keypoints of the next keypoint
    is_keypoint: bool          # the observation was taken on arrival at a keypoint (or at the start)
    state: np.ndarray          # (A,) bool truth of EpisodeRecord.atoms
    poses: np.ndarray | None = None         # (N, 4, 4) world pose of each object's box centre (objects order)
    half_extents: np.ndarray | None = None  # (N, 3) half sizes of each object's box


@dataclass
class EpisodeRecord:
    """A whole demonstration: scene, symbolic plan, keypoints and annotated observations."""

    task: str
    seed: int
    objects: dict[str, str]                 # name -> PDDL type, scene order
    atoms: list[Atom]                       # candidate atoms (sim.predicates.all_ground_atoms)
    plan: list[Action]
    keypoints: list[Keypoint]
    keypoint_actions: list[int]             # index into plan of each keypoint's action
    references: dict[str, np.ndarray]       # name -> (S, S, 3) uint8 canonical view
    steps: list[Step]
    scene: dict[str, Any] = field(default_factory=dict)   # SceneSpec.to_dict()
    success: bool = True
    attempt: int = 0
    failures: list[dict[str, Any]] = field(default_factory=list)  # earlier attempts: seed, cause
    software: dict[str, str] = field(default_factory=dict)

    def action(self, step: Step) -> Action:
        return self.plan[step.action_index]

    def next_keypoint(self, step: Step) -> Keypoint:
        return self.keypoints[step.keypoint_index]


def software_versions() -> dict[str, str]:
    """Versions that determine an episode's content."""
    import pydrake

    out = {"python": platform.python_version(), "numpy": np.__version__, "h5py": h5py.__version__,
           "hdf5": h5py.version.hdf5_version, "schema": str(SCHEMA_VERSION)}
    try:
        from importlib.metadata import version
        out["drake"] = version("drake")
        out["tampil"] = version("tampil")
    except Exception:  # pragma: no cover - not installed as a distribution
        out["drake"] = getattr(pydrake, "__version__", "unknown")
    return out


# ----------------------------------------------------------------------------------------------
# Writing

def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """float32 metres -> uint16 millimetres (rounded; beyond 65.535 m saturates)."""
    return np.clip(np.round(np.asarray(depth, dtype=np.float64) * 1000.0), 0, 65535).astype(np.uint16)


def _check_record(r: EpisodeRecord) -> None:
    if not r.steps:
        raise ValueError(f"episode {r.task}/{r.seed}: no steps")
    if len(r.keypoints) != len(r.keypoint_actions):
        raise ValueError("keypoint_actions must give one action index per keypoint")
    cams = list(r.steps[0].observation.cameras)
    for i, s in enumerate(r.steps):
        if list(s.observation.cameras) != cams:
            raise ValueError(f"step {i}: cameras {list(s.observation.cameras)} differ from step 0's {cams}")
        if not 0 <= s.action_index < len(r.plan):
            raise ValueError(f"step {i}: action_index {s.action_index} outside the plan of {len(r.plan)}")
        if not 0 <= s.keypoint_index < len(r.keypoints):
            raise ValueError(f"step {i}: keypoint_index {s.keypoint_index} outside {len(r.keypoints)} keypoints")
        if np.shape(s.state) != (len(r.atoms),):
            raise ValueError(f"step {i}: state has shape {np.shape(s.state)}, expected ({len(r.atoms)},)")
        n = len(r.objects)
        if s.poses is None or np.shape(s.poses) != (n, 4, 4) or np.shape(s.half_extents) != (n, 3):
            raise ValueError(f"step {i}: schema {SCHEMA_VERSION} needs poses (N, 4, 4) and half_extents (N, 3) "
                             f"of the {n} objects")
    missing = [n for n in r.objects if n not in r.references]
    if missing:
        raise ValueError(f"no canonical view of {missing}")


def write_episode(path: str | Path, record: EpisodeRecord) -> Path:
    """Write `record` to `path` atomically: nothing appears at `path` until it is complete."""
    _check_record(record)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w", track_order=True) as f:
            _write(f, record)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _write(f: h5py.File, r: EpisodeRecord) -> None:
    steps = r.steps
    obs0 = steps[0].observation
    cams = list(obs0.cameras)
    names = list(r.objects)
    a = f.attrs
    a["format"] = FORMAT
    a["schema_version"] = SCHEMA_VERSION
    a["task"] = r.task
    a["seed"] = int(r.seed)
    a["attempt"] = int(r.attempt)
    a["success"] = bool(r.success)
    a["num_steps"] = len(steps)
    a["software"] = json.dumps(r.software or software_versions(), sort_keys=True)
    a["cameras"] = json.dumps(cams)
    a["instances"] = json.dumps(list(obs0.instances))
    a["objects"] = json.dumps(names)
    a["object_types"] = json.dumps([r.objects[n] for n in names])
    a["atoms"] = json.dumps([str(x) for x in r.atoms])
    a["plan"] = json.dumps([str(x) for x in r.plan])
    a["scene"] = json.dumps(r.scene, sort_keys=True)
    a["failures"] = json.dumps(r.failures, sort_keys=True)

    def put(name, data, image=False):
        data = np.asarray(data)
        kw = dict(_IMAGE, chunks=(1,) + data.shape[1:]) if image else {}
        f.create_dataset(name, data=data, track_times=False, **kw)

    refs = np.stack([np.asarray(r.references[n], dtype=np.uint8) for n in names]) if names else np.zeros((0, 1, 1, 3), np.uint8)
    put("references/rgb", refs, image=bool(names))
    for c in cams:
        imgs = [s.observation.cameras[c] for s in steps]
        put(f"cameras/{c}/rgb", np.stack([i.rgb for i in imgs]).astype(np.uint8), image=True)
        put(f"cameras/{c}/depth", np.stack([depth_to_mm(i.depth) for i in imgs]), image=True)
        put(f"cameras/{c}/mask", np.stack([i.mask for i in imgs]).astype(np.int16), image=True)
        put(f"cameras/{c}/K", np.stack([i.K for i in imgs]).astype(np.float64))
        put(f"cameras/{c}/X_WC", np.stack([i.X_WC for i in imgs]).astype(np.float64))
    o = [s.observation for s in steps]
    put("robot/q", np.stack([x.q for x in o]).astype(np.float64))
    put("robot/dq", np.stack([x.dq for x in o]).astype(np.float64))
    put("robot/gripper", np.array([x.gripper for x in o], dtype=np.float64))
    put("robot/ee_pose", np.stack([x.ee_pose for x in o]).astype(np.float64))
    put("robot/time", np.array([x.time for x in o], dtype=np.float64))
    ai = np.array([s.action_index for s in steps], dtype=np.int32)
    put("action/index", ai)
    f.create_dataset("action/text", data=np.array([str(r.plan[i]) for i in ai], dtype=object),
                     dtype=h5py.string_dtype(), track_times=False)
    ki = np.array([s.keypoint_index for s in steps], dtype=np.int32)
    kp_pos = np.stack([k.position for k in r.keypoints])
    kp_quat = np.stack([k.quaternion for k in r.keypoints])
    kp_open = np.array([k.gripper_open for k in r.keypoints], dtype=bool)
    put("keypoint/index", ki)
    put("keypoint/position", kp_pos[ki])
    put("keypoint/quaternion", kp_quat[ki])
    put("keypoint/gripper_open", kp_open[ki])
    put("keypoint/is_keypoint", np.array([s.is_keypoint for s in steps], dtype=bool))
    put("keypoints/position", kp_pos)
    put("keypoints/quaternion", kp_quat)
    put("keypoints/gripper_open", kp_open)
    put("keypoints/action_index", np.array(r.keypoint_actions, dtype=np.int32))
    state = np.stack([np.asarray(s.state, dtype=bool) for s in steps])
    f.create_dataset("state/atoms", data=state, track_times=False, chunks=True, **_IMAGE)
    put("objects/pose", np.stack([np.asarray(s.poses, np.float64).reshape(len(names), 4, 4) for s in steps]))
    put("objects/half_extents", np.stack([np.asarray(s.half_extents, np.float64).reshape(len(names), 3)
                                          for s in steps]))


# ----------------------------------------------------------------------------------------------
# Reading

class EpisodeFile:
    """Lazy reader of one episode file. Use as a context manager or call `close()`.

    Header fields (task, seed, objects, atoms, plan, keypoints, references) are read on open;
    `observation(i)` / `step(i)` read one step's arrays."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: no such episode file")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as err:
            raise DatasetError(f"{self.path}: not a readable HDF5 file (truncated or corrupt?): {err}") from None
        try:
            self._read_header()
        except DatasetError:
            self.close()
            raise
        except (OSError, KeyError, ValueError, TypeError) as err:
            self.close()
            raise DatasetError(f"{self.path}: corrupt episode header: {err}") from None

    def _attr(self, key: str):
        try:
            return self._f.attrs[key]
        except KeyError:
            raise DatasetError(f"{self.path}: missing attribute {key!r}") from None

    def _json(self, key: str):
        try:
            return json.loads(self._attr(key))
        except json.JSONDecodeError as err:
            raise DatasetError(f"{self.path}: attribute {key!r} is not valid JSON: {err}") from None

    def _read_header(self) -> None:
        if self._attr("format") != FORMAT:
            raise DatasetError(f"{self.path}: not a {FORMAT} file (format={self._attr('format')!r})")
        version = int(self._attr("schema_version"))
        if version not in READABLE_SCHEMAS:
            raise DatasetError(f"{self.path}: schema_version {version}, this code reads "
                               f"{', '.join(map(str, READABLE_SCHEMAS))}")
        self.schema_version = version
        self.task = str(self._attr("task"))
        self.seed = int(self._attr("seed"))
        self.attempt = int(self._attr("attempt"))
        self.success = bool(self._attr("success"))
        self.num_steps = int(self._attr("num_steps"))
        self.software = self._json("software")
        self.cameras = tuple(self._json("cameras"))
        self.instances = tuple(self._json("instances"))
        names = self._json("objects")
        self.objects = dict(zip(names, self._json("object_types")))
        self.atoms = [Atom.parse(s) for s in self._json("atoms")]
        self.plan = [Action.parse(s) for s in self._json("plan")]
        self.scene = self._json("scene")
        self.failures = self._json("failures")
        refs = self._data("references/rgb")
        self.references = {n: refs[i] for i, n in enumerate(names)}
        self.keypoints = [Keypoint(p, q, g) for p, q, g in zip(
            self._data("keypoints/position"), self._data("keypoints/quaternion"), self._data("keypoints/gripper_open"))]
        self.keypoint_actions = [int(x) for x in self._data("keypoints/action_index")]
        self.action_index = self._data("action/index").astype(int)
        self.keypoint_index = self._data("keypoint/index").astype(int)
        self.is_keypoint = self._data("keypoint/is_keypoint").astype(bool)
        for key, arr in (("action/index", self.action_index), ("keypoint/index", self.keypoint_index)):
            if len(arr) != self.num_steps:
                raise DatasetError(f"{self.path}: {key} has {len(arr)} entries, num_steps is {self.num_steps}")

    def _data(self, key: str, index=()) -> np.ndarray:
        try:
            ds = self._f[key]
        except KeyError:
            raise DatasetError(f"{self.path}: missing dataset {key!r}") from None
        try:
            return ds[index] if index != () else ds[()]
        except (OSError, ValueError) as err:
            raise DatasetError(f"{self.path}: cannot read {key!r} (truncated or corrupt?): {err}") from None

    def array(self, key: str) -> np.ndarray:
        """One stored array whole, by its path in the layout ("cameras/front/rgb", "robot/q", ...):
        bulk reads for caches (one decompression pass per episode)."""
        return self._data(key)

    def __len__(self) -> int:
        return self.num_steps

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        f = getattr(self, "_f", None)
        if f is not None:
            f.close()
            self._f = None

    def _check(self, i: int) -> int:
        if not -self.num_steps <= i < self.num_steps:
            raise IndexError(f"{self.path}: step {i} outside 0..{self.num_steps - 1}")
        return i % self.num_steps

    def camera(self, i: int, name: str) -> CameraImage:
        i = self._check(i)
        g = f"cameras/{name}/"
        return CameraImage(name, self._data(g + "rgb", i), self._data(g + "depth", i).astype(np.float32) / 1000.0,
                           self._data(g + "mask", i), self._data(g + "K", i), self._data(g + "X_WC", i))

    def observation(self, i: int, cameras: Sequence[str] | None = None) -> Observation:
        i = self._check(i)
        cams = self.cameras if cameras is None else tuple(cameras)
        return Observation({c: self.camera(i, c) for c in cams}, self.instances, self._data("robot/q", i),
                           self._data("robot/dq", i), float(self._data("robot/gripper", i)),
                           self._data("robot/ee_pose", i), float(self._data("robot/time", i)))

    def state(self, i: int) -> np.ndarray:
        return self._data("state/atoms", self._check(i)).astype(bool)

    def states(self) -> np.ndarray:
        """(T, A) bool: the whole symbolic trajectory."""
        return self._data("state/atoms").astype(bool)

    def object_poses(self, i: int | slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """(poses (N, 4, 4), half extents (N, 3)) of every object at step i (a slice: (T', ...)):
        supervision and scoring only. DatasetError for schema-1 files, which do not store them."""
        if self.schema_version < 2:
            raise DatasetError(f"{self.path}: schema 1 episode has no object poses; regenerate the dataset "
                               "with this version (python -m sim.generate ...)")
        index = self._check(i) if isinstance(i, (int, np.integer)) else i
        return self._data("objects/pose", index), self._data("objects/half_extents", index)

    def step(self, i: int, cameras: Sequence[str] | None = None) -> Step:
        i = self._check(i)
        poses, half = self.object_poses(i) if self.schema_version >= 2 else (None, None)
        return Step(self.observation(i, cameras), int(self.action_index[i]), int(self.keypoint_index[i]),
                    bool(self.is_keypoint[i]), self.state(i), poses, half)

    def action(self, i: int) -> Action:
        return self.plan[self.action_index[self._check(i)]]

    def next_keypoint(self, i: int) -> Keypoint:
        return self.keypoints[self.keypoint_index[self._check(i)]]

    def record(self) -> EpisodeRecord:
        """Everything, in memory."""
        return EpisodeRecord(self.task, self.seed, dict(self.objects), list(self.atoms), list(self.plan),
                             list(self.keypoints), list(self.keypoint_actions), dict(self.references),
                             [self.step(i) for i in range(self.num_steps)], self.scene, self.success,
                             self.attempt, self.failures, self.software)


def read_episode(path: str | Path) -> EpisodeRecord:
    """Read a whole episode file (DatasetError naming the file when it is not a valid one)."""
    with EpisodeFile(path) as ep:
        return ep.record()


def episode_files(root: str | Path) -> list[Path]:
    """Every episode file under `root` (sorted; temporary files of unfinished writes skipped)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset directory")
    return sorted(p for p in root.rglob("*.h5") if not p.name.startswith("."))
