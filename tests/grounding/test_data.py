"""The frame cache: decoded once, memory-mapped, identical to the episode files it came from."""
import json

import numpy as np
import pytest

from grounding.train.cache import CacheConfig, FrameCache, build, main
from grounding.inputs import resize_depth, resize_rgb, scale_intrinsics
from sim.dataset import DatasetError, EpisodeFile, episode_files


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from sim.generate import main as generate
    out = tmp_path_factory.mktemp("demos")
    assert generate(["--tasks", "pick_and_lift,turn_tap", "--episodes", "1", "--samples", "1", "--size", "32",
                     "--cameras", "front,wrist", "--no-progress", "--out", str(out)]) == 0
    return out


def test_cache_matches_the_episode_files(dataset, tmp_path):
    out = build(dataset, tmp_path / "cache", CacheConfig(size=16, cameras=("front", "wrist")), progress=False)
    cache = FrameCache(out)
    files = episode_files(dataset)
    assert len(cache.episodes) == 2 and len(cache) == sum(len(EpisodeFile(p)) for p in files)
    for e in cache.episodes:
        with EpisodeFile(dataset / e["path"]) as ep:
            assert e["atoms"] == [str(a) for a in ep.atoms] and e["objects"] == list(ep.objects)
            for t in (0, len(ep) - 1):
                m = e["start"] + t
                assert cache.episode_of(m) == cache.episodes.index(e)
                assert np.array_equal(cache.state(m), ep.state(t))
                obs = ep.observation(t)
                assert np.array_equal(cache.array("rgb")[m, 1], resize_rgb(obs.cameras["wrist"].rgb[None], 16)[0])
                mm = np.round(obs.cameras["front"].depth * 1000).astype(np.uint16)
                assert np.array_equal(cache.array("depth")[m, 0], resize_depth(mm[None], 16)[0])
                assert np.allclose(cache.array("X_WC")[m, 0], obs.cameras["front"].X_WC, atol=1e-6)
                assert np.allclose(cache.array("robot")[m, :7], obs.q, atol=1e-6)
                poses, half = ep.object_poses(t)
                assert np.allclose(cache.array("poses")[m, :len(poses)], poses, atol=1e-6)
            k = 0
            assert np.array_equal(cache.array("references")[cache.episodes.index(e), k], ep.references[e["objects"][k]])
            # the policy's view: current action, its arguments' slots, the next keypoint, progress
            lo, hi = e["start"], e["start"] + e["steps"]
            from planner import Action
            from planner.vocabulary import action_id
            for t in range(0, e["steps"], 5):
                a = Action.parse(ep.array("action/text")[t].decode())
                row = cache.array("action")[lo + t]
                assert row[0] == action_id(a.name) and [e["objects"][i] for i in row[1:] if i >= 0] == list(a.args)
            assert np.allclose(cache.array("keypoint")[lo:hi, :3], ep.array("keypoint/position"), atol=1e-6)
            assert np.array_equal(cache.array("keypoint")[lo:hi, 7], ep.array("keypoint/gripper_open"))
            progress = cache.array("progress")[lo:hi]
            of = ep.array("keypoints/action_index")
            assert (progress[:, 0] >= 0).all() and (progress[:, 0] < progress[:, 1]).all()
            assert set(progress[:, 1]) <= {int((of == a).sum()) for a in set(of)}
            assert cache.array("mask")[lo:hi].max() <= len(e["objects"])


def test_rescaled_intrinsics_project_the_same_point():
    K = np.array([[110.0, 0, 64.0], [0, 110.0, 64.0], [0, 0, 1]])
    p = np.array([0.1, -0.05, 1.0])
    u = K @ p / p[2]
    v = scale_intrinsics(K, (128, 128), 32) @ p / p[2]
    assert np.allclose(v[:2], u[:2] * 32 / 128)
    img = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(1, 4, 4, 3)
    assert resize_rgb(img, 2)[0, 0, 0, 0] == round(np.mean(img[0, :2, :2, 0]))


def test_an_interrupted_cache_resumes_and_a_finished_one_is_kept(dataset, tmp_path, monkeypatch):
    import grounding.train.cache as data
    calls = []
    real = data.resize_rgb

    def dies_on_second_episode(rgb, size):
        calls.append(1)
        if len(calls) == 3:          # two cameras an episode: the second episode's first camera
            raise KeyboardInterrupt
        return real(rgb, size)

    monkeypatch.setattr(data, "resize_rgb", dies_on_second_episode)
    out = tmp_path / "cache"
    with pytest.raises(KeyboardInterrupt):
        build(dataset, out, CacheConfig(size=16, cameras=("front", "wrist")), progress=False)
    assert not (out / "index.json").exists()
    assert json.loads((out / "progress.json").read_text())["done"] == [0]
    with pytest.raises(DatasetError, match="not a finished frame cache"):
        FrameCache(out)
    resumed = []
    monkeypatch.setattr(data, "resize_rgb", lambda rgb, size: resumed.append(1) or real(rgb, size))
    build(dataset, out, CacheConfig(size=16, cameras=("front", "wrist")), progress=False)
    assert len(resumed) == 2          # only the unfinished episode's two cameras
    assert build(dataset, out, CacheConfig(size=16, cameras=("front", "wrist")), progress=False) == out
    assert len(resumed) == 2          # a finished cache is kept as it is
    monkeypatch.setattr(data, "resize_rgb", real)
    fresh = build(dataset, tmp_path / "fresh", CacheConfig(size=16, cameras=("front", "wrist")), progress=False)
    for name in ("rgb", "depth", "state", "poses", "references"):
        assert np.array_equal(FrameCache(out).array(name), FrameCache(fresh).array(name)), name
    with pytest.raises(DatasetError, match="another config"):
        build(dataset, out, CacheConfig(size=8, cameras=("front", "wrist")), progress=False)


def test_cli_errors_name_the_problem(dataset, tmp_path, capsys):
    assert main([str(dataset), "--out", str(tmp_path / "c"), "--cameras", "front,left_shoulder", "--no-progress"]) == 2
    assert "no camera left_shoulder" in capsys.readouterr().err
    assert main([str(tmp_path / "nothing"), "--out", str(tmp_path / "d")]) == 2


def test_mix_gives_each_cache_its_share_of_the_draws():
    from types import SimpleNamespace

    from grounding.train.trainer import draw_weights, parse_mix
    small, large = list(range(100)), list(range(900))
    cache = SimpleNamespace(parts=[small, large], path="a,b")
    pool = np.setdiff1d(np.arange(1000), np.arange(0, 1000, 10))   # held-out observations are not drawn
    p = draw_weights(cache, pool, parse_mix("1,1"))
    assert p.shape == pool.shape and abs(p.sum() - 1) < 1e-12
    draws = np.random.default_rng(0).choice(pool, 20000, p=p)
    assert abs((draws < 100).mean() - 0.5) < 0.02                  # half from the small cache, by its size 10%
    assert draw_weights(cache, pool, ()) is None
    with pytest.raises(ValueError, match="3 shares for 2 caches"):
        draw_weights(cache, pool, (1, 1, 1))
    with pytest.raises(ValueError, match="--mix"):
        parse_mix("1,x")
