"""The cached training view of a generated dataset: every observation decoded once, resized, and
kept as memory-mapped arrays, so that training epochs are not spent in gzip.

    python -m grounding.train.cache data/demos --out data/cache/demos-64 [--size 64] [--cameras front,...]

CACHE/ holds one `.npy` file per field (`np.load(..., mmap_mode="r")` maps it) and `index.json`
(episodes, their objects, candidate atoms and offsets; written last: a cache without it is
unfinished and resumes). M observations, C cameras, S pixels, E episodes, N_MAX objects:

    rgb.npy        (M, C, S, S, 3) uint8    colour, box-filtered to S
    depth.npy      (M, C, S, S)    uint16   millimetres, nearest-neighbour (no blended edges), 0 = none
    K.npy          (M, C, 3, 3)    float32  intrinsics rescaled to S; X_WC.npy (M, C, 4, 4) float32
    robot.npy      (M, 8)          float32  arm q (7), gripper opening (m)
    ee_pose.npy    (M, 4, 4)       float32
    state.npy      (sum over episodes of T_e * A_e,) uint8  truth of each episode's candidate atoms
    poses.npy      (M, N_MAX, 4, 4) float32, half_extents.npy (M, N_MAX, 3) float32  (supervision only)
    mask.npy       (M, C, S, S)    uint8    object slot + 1 of each pixel (0: table, robot, particles),
                                            nearest-neighbour like depth (supervision only)
    action.npy     (M, 3)          int16    the current action: its id (`planner.vocabulary.action_id`)
                                            and its arguments' object slots (-1: none)
    keypoint.npy   (M, 8)          float32  the next keypoint: position (3), quaternion w x y z (4),
                                            gripper open (1): the policy's target
    progress.npy   (M, 2)          int16    that keypoint's place in its action, the action's count
    is_keypoint.npy (M,)           uint8    the observation was taken at a keypoint
    references.npy (E, N_MAX, R, R, 3) uint8  canonical views, episode object order

Object poses and masks are privileged (supervision and scoring, never a model input); schema-1
episodes have no poses, and caching them is an error naming the file.
"""
from __future__ import annotations

from common.files import read_json

from common.cli import command_parser

from common.report import fail

import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from grounding.inputs import resize_depth, resize_rgb, scale_intrinsics
from sim.dataset import DatasetError, EpisodeFile, episode_files

INDEX = "index.json"


PROGRESS = "progress.json"


FORMAT = "tampil-frame-cache"


VERSION = 3          # 2: masks; 3: actions and keypoints


@dataclass(frozen=True)
class CacheConfig:
    size: int = 64
    cameras: tuple[str, ...] = ("front", "left_shoulder", "right_shoulder", "wrist")

    def __post_init__(self):
        if self.size < 8:
            raise ValueError(f"cache size must be at least 8 pixels, got {self.size}")
        if not self.cameras:
            raise ValueError("cache: at least one camera")


def _write_json(path: Path, data) -> None:
    from common.files import atomic_write_text
    atomic_write_text(path, json.dumps(data, indent=1, sort_keys=True))


def build(data: str | Path, out: str | Path, config: CacheConfig = CacheConfig(), progress: bool = True) -> Path:
    """Decode every episode under `data` into the cache `out` (resumes an unfinished one)."""
    data, out = Path(data), Path(out)
    paths = episode_files(data)
    if not paths:
        raise DatasetError(f"{data}: no episode files")
    episodes = []
    for p in paths:
        with EpisodeFile(p) as ep:
            missing = [c for c in config.cameras if c not in ep.cameras]
            if missing:
                raise DatasetError(f"{p}: no camera {', '.join(missing)} (it has {', '.join(ep.cameras)})")
            if ep.schema_version < 2:
                raise DatasetError(f"{p}: schema 1 episode has no object poses; regenerate the dataset")
            episodes.append({"path": str(p.relative_to(data)), "task": ep.task, "seed": ep.seed,
                             "steps": len(ep), "objects": list(ep.objects), "types": list(ep.objects.values()),
                             "atoms": [str(a) for a in ep.atoms], "ref_size": int(next(iter(ep.references.values())).shape[0]),
                             "success": bool(ep.success)})
    start = np.cumsum([0] + [e["steps"] for e in episodes])
    state_start = np.cumsum([0] + [e["steps"] * len(e["atoms"]) for e in episodes])
    for e, s, a in zip(episodes, start, state_start):
        e["start"], e["state_start"] = int(s), int(a)
    M, C, S = int(start[-1]), len(config.cameras), config.size
    n_max = max(len(e["objects"]) for e in episodes)
    R = max(e["ref_size"] for e in episodes)
    index = {"format": FORMAT, "version": VERSION, "config": asdict(config), "source": str(data), "observations": M,
             "max_objects": n_max, "episodes": episodes}
    plan = json.loads(json.dumps({"version": VERSION, "config": asdict(config), "paths": [e["path"] for e in episodes],
                                  "observations": M}))   # as read back from JSON (tuples become lists)
    out.mkdir(parents=True, exist_ok=True)
    if (out / INDEX).is_file():
        old = json.loads((out / INDEX).read_text())
        if old.get("version") != VERSION:
            raise DatasetError(f"{out}: a cache of an older grounding.data (version {old.get('version', 1)}, "
                               f"needs {VERSION}); delete it or choose another --out")
        if old.get("config") != plan["config"] or [e["path"] for e in old.get("episodes", [])] != plan["paths"]:
            raise DatasetError(f"{out}: a finished cache of other episodes or another config; choose another --out")
        return out
    prog_path = out / PROGRESS
    prog = json.loads(prog_path.read_text()) if prog_path.is_file() else {}
    if prog.get("plan") != plan:    # a fresh cache (or an unfinished one of something else): start over
        prog = {"plan": plan, "done": []}
        for old in out.glob("*.npy"):
            old.unlink()
    shapes = {"rgb": ((M, C, S, S, 3), np.uint8), "depth": ((M, C, S, S), np.uint16), "K": ((M, C, 3, 3), np.float32),
              "X_WC": ((M, C, 4, 4), np.float32), "robot": ((M, 8), np.float32), "ee_pose": ((M, 4, 4), np.float32),
              "state": ((int(state_start[-1]),), np.uint8), "poses": ((M, n_max, 4, 4), np.float32),
              "half_extents": ((M, n_max, 3), np.float32), "references": ((len(episodes), n_max, R, R, 3), np.uint8),
              "mask": ((M, C, S, S), np.uint8), "action": ((M, 3), np.int16), "keypoint": ((M, 8), np.float32),
              "progress": ((M, 2), np.int16), "is_keypoint": ((M,), np.uint8)}
    arrays = {k: np.lib.format.open_memmap(out / f"{k}.npy", mode="r+" if (out / f"{k}.npy").is_file() else "w+",
                                           dtype=dt, shape=shape) for k, (shape, dt) in shapes.items()}
    done = set(prog["done"])
    todo = [i for i in range(len(episodes)) if i not in done]
    from tqdm import tqdm
    for i in tqdm(todo, desc="caching", disable=not progress):
        e = episodes[i]
        lo, hi = e["start"], e["start"] + e["steps"]
        with EpisodeFile(data / e["path"]) as ep:
            slot = np.zeros(len(ep.instances) + 1, np.uint8)     # instance id -> object slot + 1
            for k, name in enumerate(ep.instances):
                if name in e["objects"]:
                    slot[k + 1] = e["objects"].index(name) + 1
            for c, cam in enumerate(config.cameras):
                g = f"cameras/{cam}/"
                rgb = ep.array(g + "rgb")
                arrays["rgb"][lo:hi, c] = resize_rgb(rgb, S)
                arrays["depth"][lo:hi, c] = resize_depth(ep.array(g + "depth"), S)
                arrays["K"][lo:hi, c] = scale_intrinsics(ep.array(g + "K"), rgb.shape[1:3], S)
                arrays["X_WC"][lo:hi, c] = ep.array(g + "X_WC")
                arrays["mask"][lo:hi, c] = slot[resize_depth(ep.array(g + "mask"), S).clip(0, len(slot) - 1)]
            arrays["robot"][lo:hi, :7] = ep.array("robot/q")
            arrays["robot"][lo:hi, 7] = ep.array("robot/gripper")
            arrays["ee_pose"][lo:hi] = ep.array("robot/ee_pose")
            a = len(e["atoms"])
            arrays["state"][e["state_start"]:e["state_start"] + e["steps"] * a] = ep.states().reshape(-1)
            poses, half = ep.object_poses()
            n = len(e["objects"])
            arrays["poses"][lo:hi, :n], arrays["half_extents"][lo:hi, :n] = poses, half
            arrays["action"][lo:hi] = _actions(ep.array("action/text"), e["objects"])
            arrays["keypoint"][lo:hi, :3] = ep.array("keypoint/position")
            arrays["keypoint"][lo:hi, 3:7] = ep.array("keypoint/quaternion")
            arrays["keypoint"][lo:hi, 7] = ep.array("keypoint/gripper_open")
            arrays["is_keypoint"][lo:hi] = ep.array("keypoint/is_keypoint")
            of = np.asarray(ep.array("keypoints/action_index"))          # (K,) the action of each keypoint
            nxt = np.asarray(ep.array("keypoint/index"))                 # (T,) the next keypoint
            first = np.searchsorted(of, of)                              # first keypoint of each one's action
            arrays["progress"][lo:hi, 0] = nxt - first[nxt]
            arrays["progress"][lo:hi, 1] = np.bincount(of, minlength=of.max() + 1)[of[nxt]]
            for k, name in enumerate(e["objects"]):
                ref = ep.references[name]
                arrays["references"][i, k, :ref.shape[0], :ref.shape[1]] = ref
        for arr in arrays.values():
            arr.flush()
        prog["done"].append(i)
        _write_json(prog_path, prog)
    _write_json(out / INDEX, index)
    os.unlink(prog_path)
    return out


def _actions(texts, objects: list[str]) -> np.ndarray:
    """(T,) action texts -> (T, 3) int16: action id, argument slots (-1: none)."""
    from planner import Action
    from planner.vocabulary import action_id
    out = np.full((len(texts), 3), -1, np.int16)
    cache: dict = {}
    for t, text in enumerate(texts):
        text = text.decode() if isinstance(text, bytes) else str(text)
        if text not in cache:
            a = Action.parse(text)
            cache[text] = [action_id(a.name)] + [objects.index(x) for x in a.args][:2]
        row = cache[text]
        out[t, :len(row)] = row
    return out


class FrameCache:
    """A finished cache, memory-mapped: `cache.episodes[e]` (objects, atoms, start, steps),
    `cache.array(name)`, `cache.state(m)` the atoms' truth at observation m, `cache.episode_of(m)`."""

    def camera_index(self, cameras) -> list[int]:
        """The cache's index of each of `cameras`; DatasetError naming the cache when one is missing."""
        have = self.config.cameras
        missing = [c for c in cameras if c not in have]
        if missing:
            raise DatasetError(f"{self.path}: cached without camera {', '.join(missing)} (it has {', '.join(have)})")
        return [have.index(c) for c in cameras]

    def __init__(self, path: str | Path):
        self.path = Path(path)
        index = self.path / INDEX
        if not index.is_file():
            raise DatasetError(f"{self.path}: not a finished frame cache (no {INDEX}; rerun python -m grounding.train.cache)")
        meta = read_json(index, DatasetError)
        if meta.get("format") != FORMAT:
            raise DatasetError(f"{index}: not a {FORMAT} index")
        if meta.get("version") != VERSION:
            raise DatasetError(f"{index}: made by an older grounding.data (version {meta.get('version', 1)}, "
                               f"needs {VERSION}); rebuild it with python -m grounding.train.cache")
        self.config = CacheConfig(meta["config"]["size"], tuple(meta["config"]["cameras"]))
        self.episodes = meta["episodes"]
        self.observations = meta["observations"]
        self._starts = np.array([e["start"] for e in self.episodes])
        self._arrays: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return self.observations

    def array(self, name: str) -> np.ndarray:
        if name not in self._arrays:
            path = self.path / f"{name}.npy"
            try:
                self._arrays[name] = np.load(path, mmap_mode="r")
            except (OSError, ValueError) as err:
                raise DatasetError(f"{path}: cannot map the cache array: {err}") from None
        return self._arrays[name]

    def episode_of(self, m: int) -> int:
        if not 0 <= m < self.observations:
            raise IndexError(f"{self.path}: observation {m} outside 0..{self.observations - 1}")
        return int(np.searchsorted(self._starts, m, side="right") - 1)

    def state(self, m: int) -> np.ndarray:
        e = self.episodes[self.episode_of(m)]
        a = len(e["atoms"])
        off = e["state_start"] + (m - e["start"]) * a
        return self.array("state")[off:off + a].astype(bool)


class StackedArrays:
    """Read-only rows of several arrays stacked along axis 0 (trailing axes zero-padded to the
    largest): what `ConcatCache.array` returns; indexing gives numpy arrays."""

    def __init__(self, parts: list[np.ndarray]):
        self.parts = parts
        self.offsets = np.cumsum([0] + [len(p) for p in parts])
        self.shape = (int(self.offsets[-1]), *np.max([p.shape[1:] for p in parts], axis=0).astype(int).tolist())
        self.dtype = parts[0].dtype

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index):
        rows, rest = (index[0], index[1:]) if isinstance(index, tuple) else (index, ())
        scalar = np.isscalar(rows) or isinstance(rows, (int, np.integer))
        idx = np.arange(self.shape[0])[rows] if isinstance(rows, slice) else np.atleast_1d(np.asarray(rows, np.int64))
        out = np.zeros((len(idx), *self.shape[1:]), self.dtype)
        which = np.searchsorted(self.offsets, idx, side="right") - 1
        for k in np.unique(which):
            sel = which == k
            part = np.asarray(self.parts[k][idx[sel] - self.offsets[k]])
            out[(sel, *(slice(0, n) for n in part.shape[1:]))] = part
        if not rest:
            return out[0] if scalar else out
        return out[0][rest] if scalar else out[(slice(None), *rest)]     # the rest index the trailing axes


class ConcatCache(FrameCache):
    """Several finished caches of one config read as one (episodes and observations in order):
    the demonstrations' cache and DAgger's, say. `open_caches("A,B")` makes one."""

    def __init__(self, paths):
        self.parts = [FrameCache(p) for p in paths]
        first = self.parts[0]
        other = [str(c.path) for c in self.parts[1:] if c.config != first.config]
        if other:
            raise DatasetError(f"{', '.join(other)}: cached with another size or cameras than {first.path}")
        self.path = Path(",".join(str(c.path) for c in self.parts))
        self.config = first.config
        self.episodes, m, a = [], 0, 0
        for c in self.parts:
            for e in c.episodes:
                self.episodes.append({**e, "start": e["start"] + m, "state_start": e["state_start"] + a,
                                      "path": f"{c.path.name}/{e['path']}"})
            m += len(c)
            a += len(c.array("state"))
        self.observations = m
        self._starts = np.array([e["start"] for e in self.episodes])
        self._arrays = {}

    def array(self, name: str):
        if name not in self._arrays:
            self._arrays[name] = StackedArrays([c.array(name) for c in self.parts])
        return self._arrays[name]


def open_caches(spec: str | Path) -> FrameCache:
    """A `FrameCache` of one path, or a `ConcatCache` of comma-separated ones."""
    paths = [p for p in str(spec).split(",") if p]
    return FrameCache(paths[0]) if len(paths) == 1 else ConcatCache(paths)


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m grounding.train.cache")
    ap.add_argument("data", help="a dataset directory of python -m sim.generate (or one split of it)")
    ap.add_argument("--out", required=True, help="cache directory (an unfinished one resumes)")
    ap.add_argument("--size", type=int, default=CacheConfig.size, help="pixels (square) per camera")
    ap.add_argument("--cameras", default=",".join(CacheConfig.cameras))
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        config = CacheConfig(args.size, tuple(c for c in args.cameras.split(",") if c))
        out = build(args.data, args.out, config, progress=not args.no_progress)
    except (DatasetError, ValueError) as err:
        return fail(err)
    cache = FrameCache(out)
    print(f"{out}: {len(cache)} observations of {len(cache.episodes)} episodes, {len(config.cameras)} cameras "
          f"at {config.size} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
