"""Episode files: round trip of every field, atomic writes, clear errors for bad files."""
from __future__ import annotations

import numpy as np
import pytest

from planner.symbols import Action, Atom
from sim.cameras import CameraImage, Observation
from sim.dataset import DatasetError, EpisodeFile, EpisodeRecord, Step, episode_files, read_episode, write_episode
from sim.keypoint import Keypoint, matrix_to_quaternion, quaternion_to_matrix
from sim.predicates import all_ground_atoms

CAMS = ("front", "wrist")


def synthetic_record(seed: int = 0, steps: int = 5, size: int = 16) -> EpisodeRecord:
    """An episode of random arrays (no physics): every field differs between steps."""
    rng = np.random.default_rng(seed)
    objects = {"block1": "block", "block2": "block", "marker1": "marker"}
    atoms = all_ground_atoms(objects)
    plan = [Action("pick", "block1"), Action("lift", "block1", "marker1")]
    keypoints = [Keypoint.from_matrix(_pose(rng), bool(rng.integers(2))) for _ in range(4)]
    out = []
    for t in range(steps):
        cams = {c: CameraImage(c, rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                               (rng.integers(0, 3500, (size, size)) / 1000.0).astype(np.float32),
                               rng.integers(0, 6, (size, size)).astype(np.int16),
                               np.array([[20.0, 0, 8], [0, 20, 8], [0, 0, 1]]), _pose(rng)) for c in CAMS}
        obs = Observation(cams, ("block1", "block2", "marker1", "table", "robot", "particle"), rng.normal(size=7),
                          rng.normal(size=7), float(rng.uniform(0, 0.08)), _pose(rng), 0.1 * t)
        out.append(Step(obs, action_index=min(t // 3, 1), keypoint_index=min(t, 3), is_keypoint=t % 2 == 0,
                        state=rng.integers(0, 2, len(atoms)).astype(bool),
                        poses=np.stack([_pose(rng) for _ in objects]), half_extents=rng.uniform(0.01, 0.1, (3, 3))))
    refs = {n: rng.integers(0, 256, (8, 8, 3), dtype=np.uint8) for n in objects}
    return EpisodeRecord("pick_and_lift", seed, objects, atoms, plan, keypoints, [0, 0, 1, 1], refs, out,
                         scene={"objects": []}, attempt=1, failures=[{"seed": 7, "cause": "no_path"}])


def _pose(rng) -> np.ndarray:
    q = rng.normal(size=4)
    X = np.eye(4)
    X[:3, :3] = quaternion_to_matrix(q / np.linalg.norm(q))
    X[:3, 3] = rng.normal(size=3)
    return X


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        X = _pose(rng)
        assert np.allclose(quaternion_to_matrix(matrix_to_quaternion(X[:3, :3])), X[:3, :3], atol=1e-12)
    with pytest.raises(ValueError, match="quaternion"):
        Keypoint(np.zeros(3), np.array([2.0, 0, 0, 0]), True)


def test_round_trip_every_field(tmp_path):
    rec = synthetic_record()
    path = write_episode(tmp_path / "pick_and_lift" / "ep.h5", rec)
    assert [p.name for p in tmp_path.rglob("*")] == ["pick_and_lift", "ep.h5"]  # no temporary left
    back = read_episode(path)
    for key in ("task", "seed", "objects", "atoms", "plan", "keypoints", "keypoint_actions", "scene",
                "success", "attempt", "failures"):
        assert getattr(back, key) == getattr(rec, key), key
    assert back.software["schema"] == "2" and "drake" in back.software
    assert set(back.references) == set(rec.references)
    for n in rec.references:
        assert np.array_equal(back.references[n], rec.references[n])
    assert len(back.steps) == len(rec.steps)
    for a, b in zip(rec.steps, back.steps):
        assert (a.action_index, a.keypoint_index, a.is_keypoint) == (b.action_index, b.keypoint_index, b.is_keypoint)
        assert np.array_equal(a.state, b.state)
        assert np.array_equal(a.poses, b.poses) and np.array_equal(a.half_extents, b.half_extents)
        oa, ob = a.observation, b.observation
        assert oa.instances == ob.instances and oa.time == ob.time and oa.gripper == ob.gripper
        for key in ("q", "dq", "ee_pose"):
            assert np.array_equal(getattr(oa, key), getattr(ob, key)), key
        assert list(oa.cameras) == list(ob.cameras)
        for c in CAMS:
            ca, cb = oa.cameras[c], ob.cameras[c]
            assert np.array_equal(ca.rgb, cb.rgb) and np.array_equal(ca.mask, cb.mask)
            assert np.array_equal(ca.K, cb.K) and np.array_equal(ca.X_WC, cb.X_WC)
            assert cb.depth.dtype == np.float32
            assert np.abs(ca.depth - cb.depth).max() < 1e-6  # depth in whole millimetres is exact
    with EpisodeFile(path) as ep:
        assert ep.action(4) == Action("lift", "block1", "marker1")
        assert ep.next_keypoint(4) == rec.keypoints[3]
        assert ep.states().shape == (5, len(rec.atoms))
        only = ep.observation(2, cameras=["wrist"])
        assert list(only.cameras) == ["wrist"]
        with pytest.raises(IndexError):
            ep.step(5)
    import h5py
    with h5py.File(path) as f:   # standard tools see plain arrays
        assert f["cameras/front/depth"].dtype == np.uint16
        assert f["cameras/front/rgb"].compression == "gzip"
        assert f["action/text"][0].decode() == "(pick block1)"
        assert f["keypoint/position"].shape == (5, 3)
    assert episode_files(tmp_path) == [path]


def test_invalid_record_is_refused(tmp_path):
    rec = synthetic_record()
    s0 = rec.steps[0]
    rec.steps[0] = Step(s0.observation, 5, 0, True, s0.state, s0.poses, s0.half_extents)
    with pytest.raises(ValueError, match="action_index"):
        write_episode(tmp_path / "bad.h5", rec)
    rec.steps[0] = Step(s0.observation, 0, 0, True, s0.state)     # schema 2 needs the objects' poses
    with pytest.raises(ValueError, match="poses"):
        write_episode(tmp_path / "bad.h5", rec)
    assert list(tmp_path.iterdir()) == []


def test_schema_1_files_still_read_without_poses(tmp_path):
    """A file written before schema 2 (no /objects group, schema_version 1) reads; asking for
    its poses is a clear error naming the file."""
    import h5py
    path = write_episode(tmp_path / "ep.h5", synthetic_record(steps=3))
    with h5py.File(path, "r+") as f:
        del f["objects"]
        f.attrs["schema_version"] = 1
    with EpisodeFile(path) as ep:
        assert ep.step(1).poses is None and ep.step(1).state.shape == (len(ep.atoms),)
        with pytest.raises(DatasetError, match=r"ep\.h5: schema 1 episode has no object poses"):
            ep.object_poses(1)
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = 7
    with pytest.raises(DatasetError, match="schema_version 7"):
        EpisodeFile(path)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "not_episode", "missing"])
def test_bad_files_give_clear_errors(tmp_path, damage):
    path = write_episode(tmp_path / "ep.h5", synthetic_record(steps=3))
    if damage == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(b"not hdf5 at all" * 100)
    elif damage == "not_episode":
        import h5py
        with h5py.File(path, "w") as f:
            f.attrs["format"] = "something-else"
    else:
        path.unlink()
    with pytest.raises(DatasetError, match=str(path).replace(".", r"\.")):
        read_episode(path)


# ----------------------------------------------------------------------------------------------
# Generation: interrupted and resumed runs give the same dataset as an uninterrupted one

GEN_ARGS = ["--tasks", "pick_and_lift", "--episodes", "3", "--size", "24", "--cameras", "front",
            "--samples", "1", "--seed", "5", "--no-progress"]


def _manifest_without_timing(root):
    import json
    m = json.loads((root / "manifest.json").read_text())
    for e in m["episodes"].values():
        e.pop("seconds", None)
    return m["counts"], m["episodes"]


def test_killed_generation_resumes_to_identical_files(tmp_path):
    import subprocess
    import sys
    import time

    from sim.generate import main

    killed, full = tmp_path / "killed", tmp_path / "full"
    proc = subprocess.Popen([sys.executable, "-m", "sim.generate", *GEN_ARGS, "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None and not list(killed.rglob("*_0000.h5")):
            time.sleep(0.05)
    finally:
        proc.terminate()
        proc.wait(30)
    done = episode_files(killed)
    assert 1 <= len(done) < 3, "the run was not interrupted midway"
    assert main([*GEN_ARGS, "--out", str(killed)]) == 0      # resume
    assert main([*GEN_ARGS, "--out", str(full)]) == 0        # uninterrupted, same seeds
    a, b = episode_files(killed), episode_files(full)
    assert [p.relative_to(killed) for p in a] == [p.relative_to(full) for p in b] and len(a) == 3
    assert not list(killed.rglob(".*.tmp"))
    for x, y in zip(a, b):
        assert x.read_bytes() == y.read_bytes(), x.name
    assert _manifest_without_timing(killed) == _manifest_without_timing(full)
    counts = _manifest_without_timing(full)[0]["train"]["pick_and_lift"]
    assert counts["ok"] == 3 and counts["steps"] > 0
    rec = read_episode(a[0])
    assert rec.success and rec.task == "pick_and_lift" and rec.plan[0] == Action("pick", "block1")
    # schema 2: every object's pose and box at every step; the lifted block rises with the hand
    from sim.scene import SceneSpec
    scene = SceneSpec.from_dict(rec.scene)
    names = list(rec.objects)
    first, last = rec.steps[0], rec.steps[-1]
    for k, o in enumerate(scene.objects):
        assert np.allclose(first.poses[k][:2, 3], [o.pose.x, o.pose.y], atol=0.01), o.name
        assert np.all(first.half_extents[k] > 0)
    b1 = names.index("block1")
    assert last.poses[b1][2, 3] - first.poses[b1][2, 3] > 0.1
    assert np.linalg.norm(last.poses[b1][:3, 3] - last.observation.ee_pose[:3, 3]) < 0.05


def test_episode_seeds_are_distinct_and_stable():
    from sim.generate import episode_seed
    seeds = {episode_seed(0, s, t, i, k) for s in ("train", "test") for t in ("a", "b") for i in range(20) for k in range(3)}
    assert len(seeds) == 2 * 2 * 20 * 3
    assert episode_seed(0, "train", "a", 0, 0) == episode_seed(0, "train", "a", 0, 0) < 2 ** 63


# ----------------------------------------------------------------------------------------------
# PyTorch datasets and statistics over written episodes

def test_torch_datasets_and_stats(tmp_path):
    import torch

    from sim.stats import main as stats_main
    from planner.vocabulary import action_id, predicate_id
    from sim.torch_data import GroundingDataset, PolicyDataset

    recs = [synthetic_record(seed=s, steps=4) for s in (1, 2)]
    for i, r in enumerate(recs):
        write_episode(tmp_path / "train" / r.task / f"{r.task}_{i:04d}.h5", r)
    g = GroundingDataset(tmp_path, "train")
    n_atoms = len(recs[0].atoms)
    assert len(g) == 2 * 4 * n_atoms
    # sample (episode 1, step 2, atom j) carries that atom's truth, predicate and argument views
    j = next(k for k, a in enumerate(recs[1].atoms) if a.predicate == "on")
    s = g[4 * n_atoms + 2 * n_atoms + j]
    atom = recs[1].atoms[j]
    assert s["predicate"].item() == predicate_id("on")
    assert s["truth"].item() == float(recs[1].steps[2].state[j])
    assert s["rgb"].shape == (2, 3, 16, 16) and s["depth"].shape == (2, 1, 16, 16)
    assert torch.equal(s["arguments"][0], torch.from_numpy(recs[1].references[atom.args[0]]).permute(2, 0, 1).float() / 255)
    assert s["argument_valid"].tolist() == [True, True]
    free = g[recs[0].atoms.index(Atom("free"))]
    assert free["argument_valid"].tolist() == [False, False] and free["arguments"].abs().sum() == 0
    # balanced sampling at train time; the dataset itself keeps its natural base rate
    pids, truths = g.labels()
    assert len(truths) == len(g) and truths.mean() < 0.6
    drawn = np.array(list(g.balanced_sampler(20000, seed=0)))
    for p in np.unique(pids):
        sel = pids[drawn] == p
        if len(np.unique(truths[pids == p])) == 2:
            assert abs(truths[drawn][sel].mean() - 0.5) < 0.1
    p = PolicyDataset(tmp_path, "train")
    assert len(p) == 8
    s = p[7]
    assert s["action"].item() == action_id("lift")
    assert torch.allclose(s["position"], torch.from_numpy(recs[1].keypoints[3].position).float())
    assert s["argument_valid"].tolist() == [True, True, False]
    # stats
    assert stats_main([str(tmp_path)]) == 0
    text = (tmp_path / "stats" / "stats.md").read_text()
    assert "| train/pick_and_lift | 2 | 8 |" in text and "| on |" in text
    assert (tmp_path / "stats" / "example_pick_and_lift.png").stat().st_size > 1000


def test_harder_split_generation(tmp_path):
    """--colors heldout --extra-distractors 1 --camera-jitter 5: unseen colours, one more object,
    cameras turned 5 degrees; recorded in the manifest's config."""
    import json

    from sim.cameras import DEFAULT_CAMERAS
    from sim.generate import main
    from sim.scene import HELDOUT_COLORS, SceneSpec
    args = ["--tasks", "pick_and_lift", "--episodes", "1", "--samples", "0", "--size", "32", "--no-progress",
            "--colors", "heldout", "--extra-distractors", "1", "--camera-jitter", "5", "--out", str(tmp_path)]
    assert main(args) == 0
    rec = read_episode(episode_files(tmp_path)[0])
    scene = SceneSpec.from_dict(rec.scene)
    assert len(scene.objects) == 2 + 2 + 1          # block, marker, up to 2 distractors in training, 1 more
    assert all(o.color in HELDOUT_COLORS for o in scene.objects if o.kind_info.colorful)
    front = next(c for c in DEFAULT_CAMERAS if c.name == "front")
    z_default = front.X_PC().rotation().matrix()[:, 2]
    z = rec.steps[0].observation.cameras["front"].X_WC[:3, 2]
    assert np.degrees(np.arccos(np.clip(z @ z_default, -1, 1))) == pytest.approx(5.0, abs=1e-6)
    config = json.loads((tmp_path / "manifest.json").read_text())["config"]
    assert (config["colors"], config["extra_distractors"], config["camera_jitter"]) == ("heldout", 1, 5.0)
