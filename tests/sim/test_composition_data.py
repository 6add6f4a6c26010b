"""Demonstrations of random compositions (`sim.generate --compositions`) load through the grounding
and policy data paths, and their training split holds some out."""
import pytest

from sim.dataset import EpisodeFile, episode_files


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from sim.generate import main as generate
    out = tmp_path_factory.mktemp("compositions")
    assert generate(["--episodes", "0", "--compositions", "2", "--samples", "0", "--size", "16", "--cameras", "front,wrist",
                     "--no-progress", "--out", str(out)]) == 0
    return out


def test_composition_episodes_rebuild_their_task_and_resume(dataset, capsys):
    from sim.generate import main as generate
    from sim.tasks import get_task
    files = episode_files(dataset)
    assert [p.parent.name for p in files] == ["random-v1", "random-v1"]
    for path in files:
        with EpisodeFile(path) as ep:
            task = get_task(ep.task)
            assert ep.task.startswith("random-v1-") and set(ep.objects) == set(task.objects(task.scene(ep.seed)))
            assert len(ep.plan) >= 2
    stamps = [p.stat().st_mtime_ns for p in files]
    assert generate(["--episodes", "0", "--compositions", "2", "--samples", "0", "--size", "16", "--cameras", "front,wrist",
                     "--no-progress", "--out", str(dataset)]) == 0
    assert [p.stat().st_mtime_ns for p in files] == stamps        # resumed: nothing made twice


def test_composition_episodes_feed_the_frame_cache_and_the_policy_samples(dataset, tmp_path):
    from grounding.train.cache import CacheConfig, FrameCache, build
    from grounding.train.trainer import hold_out
    from policy.train.trainer import policy_samples
    cache = FrameCache(build(dataset, tmp_path / "cache", CacheConfig(size=16, cameras=("front", "wrist")), progress=False))
    assert len(cache.episodes) == 2 and len(cache) > 10
    samples = policy_samples(cache)
    assert len(samples.observation) > 0
    assert len(hold_out([(i, e["task"]) for i, e in enumerate(cache.episodes)], 0.05, 0)) == 1   # one family
