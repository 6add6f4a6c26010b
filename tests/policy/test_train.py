"""Policy training: samples of a frame cache (keypoints, done), a tiny policy overfitting a tiny
dataset, resumed training, encoder initialisation, per-action losses, the CLI, and the learned
policy on live observations and in the closed loop."""
import json

import numpy as np
import pytest
import torch

from grounding.train.cache import CacheConfig, FrameCache, build
from policy.model import PolicyConfig, actions
from policy.train.trainer import Batches, TrainConfig, dataset_losses, initial_net, metrics, policy_samples, train
from policy.model import load_checkpoint
from sim.dataset import DatasetError

TINY = {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2, "patch": 8}
POLICY = PolicyConfig(encoder_config=TINY, dim=64)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Two pick_and_lift episodes (pick block1: 4 keypoints, lift block1 marker1: 1) at 32 px, cached at 16."""
    from sim.generate import main as generate
    root = tmp_path_factory.mktemp("policy")
    assert generate(["--tasks", "pick_and_lift", "--episodes", "2", "--samples", "0", "--size", "32",
                     "--cameras", "front", "--no-progress", "--out", str(root / "demos")]) == 0
    build(root / "demos", root / "cache", CacheConfig(size=16, cameras=("front",)), progress=False)
    return root


@pytest.fixture(scope="module")
def trained(tiny, tmp_path_factory):
    """A tiny policy trained to overfit the tiny dataset."""
    out = tmp_path_factory.mktemp("run")
    n = len(policy_samples(FrameCache(tiny / "cache")))
    train(str(tiny / "cache"), str(out), 10, TrainConfig(batch=n, lr=3e-3, eval_every=100, val_fraction=0.0, augment=False,
                                                      balance_actions=False), POLICY,
          progress=False, max_steps=200, threads=1)
    return out / "last.safetensors"


def test_samples_label_keypoints_and_the_ends_of_actions(tiny):
    cache = FrameCache(tiny / "cache")
    s = policy_samples(cache)
    pick, lift = actions().index("pick"), actions().index("lift")
    assert s.done.sum() == 2 * len(cache.episodes) and s.at_keypoint[s.done].all()
    for e in cache.episodes:
        lo, last = e["start"], e["start"] + e["steps"] - 1
        mine = (s.observation >= lo) & (s.observation <= last)
        assert sorted(s.observation[mine & ~s.done]) == list(range(lo, last))     # every observation but the last
        rows = {(int(m), int(a), int(st), bool(d)) for m, a, st, d in
                zip(s.observation[mine], s.action[mine], s.step[mine], s.done[mine])}
        first_lift = lo + int(np.flatnonzero(cache.array("action")[lo:last + 1, 0] == lift)[0])
        assert (first_lift, pick, 4, True) in rows                      # pick ends where lift starts
        assert (first_lift, lift, 0, False) in rows
        assert (last, lift, 1, True) in rows                            # the episode's last observation
    assert (s.slots[s.action == lift] == [0, 1]).all() and (s.slots[s.action == pick] == [0, -1]).all()


def test_a_tiny_policy_overfits_a_tiny_dataset(tiny, trained):
    net, info = load_checkpoint(trained)
    assert info["state"]["step"] == 200 and info["train"]["lr"] == 3e-3
    batches = Batches(FrameCache(tiny / "cache"), net.cameras, net.size)
    m = metrics(net, batches, np.arange(len(batches.samples)), "cpu", TrainConfig())
    assert m["translation_m"] < 0.02 and m["rotation_deg"] < 10, m
    assert m["gripper_acc"] == 1.0 and m["done_acc"] == 1.0, m
    losses = dataset_losses(net, tiny / "cache")
    assert set(losses) == {"pick", "lift"} and losses["pick"]["n"] == 10 and losses["lift"]["n"] == 4
    assert all(set(v) == {"loss", "loss_keypoints", "n", "translation_cm", "height_cm", "rotation_deg",
                          "first_translation_cm", "first_rotation_deg"}
               and v["loss"] < 1.0 for v in losses.values())
    # medians of the elementwise |dz| <= |d|, so the vertical part never exceeds the whole
    assert all(0 <= v["height_cm"] <= v["translation_cm"] and np.isfinite([v["rotation_deg"], v["first_translation_cm"],
                                                                            v["first_rotation_deg"]]).all()
               for v in losses.values()), losses
    only = dataset_losses(net, tiny / "cache", index=np.array([0]))
    assert list(only) == ["pick"] and only["pick"]["n"] == 1


def test_training_killed_and_resumed_continues_from_the_last_checkpoint(tiny, tmp_path):
    cfg = TrainConfig(batch=4, eval_every=2, val_fraction=0.0)
    first = train(str(tiny / "cache"), str(tmp_path), 10, cfg, POLICY, progress=False, max_steps=4, threads=1)
    assert first["step"] == 4
    again = train(str(tiny / "cache"), str(tmp_path), 10, cfg, POLICY, resume=True, progress=False, max_steps=6,
                  threads=1)
    assert again["step"] == 6
    _, info = load_checkpoint(tmp_path / "last.safetensors")
    assert info["state"]["step"] == 6
    assert torch.load(tmp_path / "last.opt.pt", weights_only=True)["optimizer"]["state"][0]["step"] == 6
    steps = [int(line.split(",")[0]) for line in (tmp_path / "log.csv").read_text().splitlines()[1:]]
    assert steps == [2, 4, 6]


def test_validation_metrics_on_held_out_episodes_and_a_best_checkpoint(tiny, tmp_path):
    cfg = TrainConfig(batch=4, eval_every=2, val_fraction=0.5, anchor_weight=0.1)   # one of the two episodes
    result = train(str(tiny / "cache"), str(tmp_path), 10, cfg, POLICY, progress=False, max_steps=2, threads=1)
    assert set(result["val"]) == {"loss", "translation_m", "rotation_deg", "gripper_acc", "done_acc"}
    assert (tmp_path / "best.safetensors").is_file()
    header, row = (tmp_path / "log.csv").read_text().splitlines()[:2]
    assert row.split(",")[header.split(",").index("val_done_acc")] != ""
    assert float(row.split(",")[header.split(",").index("anchor")]) > 0          # the anchor term is trained
    with pytest.raises(DatasetError, match="no training samples"):
        train(str(tiny / "cache"), str(tmp_path / "all"), 10, TrainConfig(val_fraction=1.0), POLICY, progress=False,
              max_steps=2, threads=1)


def test_init_encoder_copies_a_grounding_checkpoint(tmp_path):
    from grounding.ootamp import OOTAMP, OOTAMPConfig
    from grounding.models import save_checkpoint
    torch.manual_seed(3)
    grounder = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",)}))
    save_checkpoint(tmp_path / "g.safetensors", grounder, "ootamp")
    net = initial_net(PolicyConfig(dim=32), tmp_path / "g.safetensors")
    assert net.config.encoder == "ootamp" and net.size == 16 and net.cameras == ("front",)
    theirs = grounder.state_dict()
    for k, v in net.encoder.state_dict().items():
        assert torch.equal(v, theirs[k]), k
    with pytest.raises(ValueError, match="dim"):
        initial_net(PolicyConfig(encoder_config={"dim": 64}), tmp_path / "g.safetensors")


def test_init_fine_tunes_a_policy_checkpoint(tiny, trained, tmp_path):
    start, _ = load_checkpoint(trained)
    cfg = TrainConfig(batch=4, eval_every=1, val_fraction=0.0, lr=0.0)     # lr 0: the weights must stay as they start
    train(str(tiny / "cache"), str(tmp_path), 10, cfg, PolicyConfig(), progress=False, max_steps=1, threads=1,
          init=str(trained))
    net, info = load_checkpoint(tmp_path / "last.safetensors")
    assert info["init"] == str(trained) and net.config == start.config       # its config, not the one passed
    theirs = start.state_dict()
    assert all(torch.equal(v, theirs[k]) for k, v in net.state_dict().items())
    with pytest.raises(ValueError, match="init-encoder"):
        train(str(tiny / "cache"), str(tmp_path / "b"), 10, cfg, POLICY, progress=False, max_steps=1, threads=1,
              init=str(trained), init_encoder=str(trained))


def test_balanced_drawing_gives_every_action_the_same_share():
    from policy.train.trainer import Samples, draw, group_by_action
    action = np.array([0] * 90 + [1] * 10)
    s = Samples(*(np.arange(100) for _ in range(2)), action, np.zeros((100, 2), int), np.zeros(100, int),
                np.zeros(100, bool), np.ones(100, bool))
    rng = np.random.default_rng(0)
    picked = draw(rng, group_by_action(s, np.arange(100)), 4000)
    share = (action[picked] == 1).mean()
    assert 0.45 < share < 0.55                                   # 10% of the samples, half of the draws
    natural = draw(rng, [np.arange(100)], 4000)
    assert 0.07 < (action[natural] == 1).mean() < 0.13


def test_heat_target_peaks_on_the_nearest_surface_and_ignores_cells_without_depth():
    from policy.train.trainer import heat_target
    # cells on a table (z = 0) 1 cm apart along x, and a block top (z = 0.05) over x in [0.10, 0.12]
    x = torch.arange(30) * 0.01
    z = torch.where((x > 0.095) & (x < 0.125), 0.05, 0.0)
    cells = torch.stack([x, torch.zeros(30), z], -1)[None]
    valid = torch.ones(1, 30, dtype=torch.bool)
    valid[0, 11] = False                                              # no depth return there
    t = heat_target(cells, valid, torch.tensor([[0.11, 0.0, 0.15]]), 0.02)   # an approach 10 cm over the block
    assert t[0, 11] == 0 and torch.isclose(t.sum(), torch.tensor(1.0))
    assert t[0, [10, 12]].sum() > 0.5                                 # the block top under the approach
    assert t[0, :5].sum() < 0.01 and t[0, 25:].sum() < 1e-3           # not the table far from it
    none = heat_target(cells, torch.zeros_like(valid), torch.zeros(1, 3), 0.02)
    assert torch.isfinite(none).all() and none.sum() == 0


def test_heat_loss_is_zero_at_the_target_and_grows_away_from_it():
    from policy.train.trainer import heat_loss, heat_target
    cells = torch.stack([torch.arange(20) * 0.01, torch.zeros(20), torch.zeros(20)], -1).reshape(1, 1, 4, 5, 3)
    valid = torch.ones(1, 1, 4, 5, dtype=torch.bool)
    target = torch.tensor([[0.05, 0.0, 0.0]])
    right = heat_target(cells, valid, target, 0.02)
    wrong = heat_target(cells, valid, torch.tensor([[0.15, 0.0, 0.0]]), 0.02)
    assert heat_loss(right, cells, valid, target, 0.02).abs().item() < 1e-5
    assert heat_loss(wrong, cells, valid, target, 0.02).item() > 1.0
    assert heat_loss(wrong, cells, torch.zeros_like(valid), target, 0.02).item() == 0


def test_anchor_loss_asks_for_the_present_anchor_nearest_the_keypoint():
    from policy.train.trainer import anchor_loss
    points = torch.tensor([[[0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.3, 0.3], [0.12, 0.0, 0.0]]])
    target = torch.tensor([[0.1, 0.0, 0.0]])
    sure = torch.tensor([[0.01, 0.01, 0.01, 0.97]])
    wrong = torch.tensor([[0.01, 0.97, 0.01, 0.01]])
    everything = torch.ones(1, 4, dtype=torch.bool)
    assert anchor_loss(sure, points, everything, target).item() < 0.05
    assert anchor_loss(wrong, points, everything, target).item() > 4.0
    # without the pixel anchor, the second argument's point (0, 0, 0) is the nearest
    no_pixel = torch.tensor([[True, True, True, False]])
    assert anchor_loss(wrong, points, no_pixel, target).item() < 0.05
    # the gradient reaches the weights, not the anchors' points
    w = torch.tensor([[0.0, 0.0, 0.0, 0.0]], requires_grad=True)
    p = points.clone().requires_grad_(True)
    anchor_loss(w.softmax(-1), p, everything, target).sum().backward()
    assert w.grad[0, 3] < 0 and p.grad is None


def test_hypotheses_fit_both_modes_of_a_label_where_one_answer_fits_neither():
    """Labels at -6 and +6 cm, half each: two hypotheses trained by `hypothesis_terms` go one to
    each mode; a single regressed answer sits between them, where pour spills."""
    from policy.model import gram_schmidt
    from policy.train.trainer import TrainConfig, hypothesis_terms
    torch.manual_seed(0)
    cfg = TrainConfig()
    labels = torch.tensor([[0.06, 0, 0], [-0.06, 0, 0]]).repeat(8, 1)
    R = torch.eye(3).expand(16, 3, 3)
    offsets = torch.nn.Parameter(torch.randn(2, 3) * 0.01)
    single = torch.nn.Parameter(torch.zeros(3))
    six = torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(16, 2, 6)
    opt = torch.optim.Adam([offsets, single], lr=0.01)
    for _ in range(600):
        out = {"positions": offsets.expand(16, 2, 3), "rotations": gram_schmidt(six), "choice": torch.zeros(16, 2)}
        t, r, c = hypothesis_terms(out, labels, R, cfg)
        loss = t.mean() + (single - labels).abs().sum(-1).mean()
        opt.zero_grad(), loss.backward(), opt.step()
    xs = sorted(offsets[:, 0].tolist())
    assert abs(xs[0] + 0.06) < 0.01 and abs(xs[1] - 0.06) < 0.01
    assert abs(single[0].item()) < 0.03                 # one answer: between the modes
    assert torch.allclose(r, torch.zeros(16), atol=1e-6)
    # the choice is taught the nearest hypothesis
    out = {"positions": torch.tensor([[[0.06, 0, 0], [-0.06, 0, 0]]]).expand(2, 2, 3),
           "rotations": torch.eye(3).expand(2, 2, 3, 3), "choice": torch.tensor([[5.0, -5.0], [5.0, -5.0]])}
    _, _, c = hypothesis_terms(out, torch.tensor([[0.06, 0, 0], [-0.06, 0, 0]]), torch.eye(3).expand(2, 3, 3), cfg)
    assert c[0] < 1 < 5 < c[1]
    _, _, c = hypothesis_terms(out, torch.tensor([[0.06, 0, 0], [-0.06, 0, 0]]), torch.eye(3).expand(2, 3, 3),
                               TrainConfig(hypothesis_temperature=0.0))
    assert c[0] < 0.01 and c[1] > 5                  # winner takes all: exactly the nearest


@pytest.mark.parametrize("temperature", [0.0, 0.5])
def test_hypotheses_split_only_over_modes_farther_apart_than_the_temperature(temperature):
    """Labels scattered +-1 cm about one point: winner-takes-all (temperature 0) splits two
    hypotheses over the halves of the scatter, which no choice can tell apart; the default
    temperature keeps them one. Labels at +-6 cm split either way (the test above)."""
    from policy.model import gram_schmidt
    from policy.train.trainer import TrainConfig, hypothesis_terms
    torch.manual_seed(0)
    cfg = TrainConfig(hypothesis_temperature=temperature)
    labels = torch.zeros(64, 3)
    labels[:, 0] = torch.linspace(-0.01, 0.01, 64)
    R = torch.eye(3).expand(64, 3, 3)
    offsets = torch.nn.Parameter(torch.randn(2, 3) * 0.001)
    six = torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(64, 2, 6)
    opt = torch.optim.Adam([offsets], lr=0.001)
    for _ in range(600):
        out = {"positions": offsets.expand(64, 2, 3), "rotations": gram_schmidt(six), "choice": torch.zeros(64, 2)}
        t, _, _ = hypothesis_terms(out, labels, R, cfg)
        opt.zero_grad(), t.mean().backward(), opt.step()
    gap = (offsets[0] - offsets[1]).abs()[0].item()
    if temperature == 0:
        assert gap > 0.006, gap
    else:
        assert gap < 0.002, gap


def test_a_tiny_policy_of_two_hypotheses_trains_and_round_trips(tiny, tmp_path):
    n = len(policy_samples(FrameCache(tiny / "cache")))
    cfg = TrainConfig(batch=n, lr=3e-3, eval_every=100, val_fraction=0.0, augment=False, balance_actions=False)
    train(str(tiny / "cache"), str(tmp_path), 10, cfg, PolicyConfig(encoder_config=TINY, dim=64, hypotheses=2),
          progress=False, max_steps=120, threads=1)
    net, _ = load_checkpoint(tmp_path / "last.safetensors")
    assert net.config.hypotheses == 2
    batches = Batches(FrameCache(tiny / "cache"), net.cameras, net.size)
    m = metrics(net, batches, np.arange(len(batches.samples)), "cpu", cfg)
    assert m["translation_m"] < 0.03 and m["gripper_acc"] == 1.0, m
    log = (tmp_path / "log.csv").read_text().splitlines()
    assert "choice" in log[0].split(",")


def test_cli(tiny, tmp_path, capsys):
    from policy.train.trainer import main
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0 and "--init-encoder" in capsys.readouterr().out
    assert main(["--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "no index.json" in capsys.readouterr().err
    assert main(["--data", str(tiny / "cache"), "--out", str(tmp_path / "o")]) == 2      # default 64 px, 4 cameras
    assert "cached without camera" in capsys.readouterr().err
    wide = json.dumps({"encoder_config": {**TINY, "size": 32}})
    assert main(["--data", str(tiny / "cache"), "--out", str(tmp_path / "o"), "--config", wide]) == 2
    assert "16 px" in capsys.readouterr().err
    config = json.dumps({"encoder_config": TINY, "dim": 32, "translation": "regress"})
    assert main(["--data", str(tiny / "cache"), "--out", str(tmp_path / "o"), "--config", config, "--max-steps", "2",
                 "--batch", "2", "--threads", "1", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["step"] == 2
    assert load_checkpoint(tmp_path / "o" / "last.safetensors")[0].config.translation == "regress"
    init = ["--init", str(tmp_path / "o" / "last.safetensors")]
    assert main(["--data", str(tiny / "cache"), "--out", str(tmp_path / "w"), *init, "--config", '{"dim": 64}']) == 2
    assert "but hypotheses" in capsys.readouterr().err


def test_learned_policy_on_live_observations_and_in_the_closed_loop(tiny, trained):
    """A live Observation gives what the cache gives; the prediction is a valid Keypoint; the
    executor runs it in physics for at least one keypoint or fails with a cause."""
    import policy
    from planner import Action
    from policy.executor import ExecutorConfig, KeypointPolicy, PolicyExecutor
    from sim.cameras import DEFAULT_CAMERAS, CameraConfig
    from sim.dataset import EpisodeFile, episode_files
    from sim.scene import SceneSpec
    from common.outcome import Outcome
    from sim.tasks import settled_world
    learned = policy.load_policy(trained)
    assert isinstance(learned, KeypointPolicy) and learned.needs_observation
    cache = FrameCache(tiny / "cache")
    batches = Batches(cache, learned.net.cameras, learned.net.size)
    with EpisodeFile(episode_files(tiny / "demos")[0]) as ep:
        obs, refs, scene = ep.observation(1), ep.references, SceneSpec.from_dict(ep.scene)
    pred = learned.predict(obs, Action("pick", "block1"), {"block1": refs["block1"]}, 1)
    assert abs(np.linalg.norm(pred.keypoint.quaternion) - 1) < 1e-6 and 0 <= pred.done <= 1
    row = int(np.flatnonzero((batches.samples.observation == 1) & ~batches.samples.done)[0])
    _, s, a, st, _ = batches.get(np.array([row]))
    with torch.no_grad():
        out = learned.net(s, a, st)
    assert np.allclose(pred.keypoint.position, out["position"][0].numpy(), atol=1e-4)
    with pytest.raises(ValueError, match="block1"):
        learned.predict(obs, Action("pick", "block1"), {}, 0)
    world = settled_world(scene, cameras=CameraConfig(width=32, height=32, cameras=DEFAULT_CAMERAS[:1]))
    outcome = PolicyExecutor(learned, ExecutorConfig(budget_factor=1.0)).execute(
        world, Action("pick", "block1"), references=refs)
    assert isinstance(outcome, Outcome)
    assert outcome.keypoints >= 1 or outcome.cause, outcome
    assert outcome.completed or outcome.cause, outcome


def test_a_locator_places_the_arguments_from_the_whole_scene(tiny, trained, tmp_path):
    """With a locator, the arguments' positions the policy anchors on are the grounder's, which sees
    every referenced object: the prediction is the network's on exactly those positions, the same
    whatever order the references come in, and unlike the policy's own; a grounder that does not
    locate is refused, naming its file."""
    import policy
    from grounding.inputs import from_observation
    from grounding.pertamp import PerTAMP, PerTAMPConfig
    from grounding.models import save_checkpoint
    from planner import Action
    from sim.dataset import EpisodeFile, episode_files
    torch.manual_seed(0)
    grounder = PerTAMP(PerTAMPConfig(size=16, cameras=("front",), dim=32, latents=8, layers=1, heads=2, patch=8))
    save_checkpoint(tmp_path / "g.safetensors", grounder, "pertamp")
    plain, located = policy.load_policy(trained), policy.load_policy(trained, locator=tmp_path / "g.safetensors")
    with EpisodeFile(episode_files(tiny / "demos")[0]) as ep:
        obs, refs = ep.observation(0), ep.references
    assert len(refs) >= 2
    action = Action("lift", "block1", "marker1")
    names = list(refs)
    with torch.no_grad():
        where = located.locator.encode(from_observation(obs, names, refs, 16, ["front"]))["position"]
        expected = where[:, [names.index("block1"), names.index("marker1")]]
        mine = from_observation(obs, ["block1", "marker1"], refs, 16, ["front"])
        step = torch.tensor([0])
        want = plain.net(mine, torch.tensor([actions().index("lift")]), step, expected)["position"][0].numpy()
    got = located.predict(obs, action, refs, 0).keypoint.position
    assert np.allclose(got, want, atol=1e-4)
    backwards = dict(reversed(list(refs.items())))
    assert np.allclose(located.predict(obs, action, backwards, 0).keypoint.position, got, atol=1e-4)
    assert not np.allclose(plain.predict(obs, action, refs, 0).keypoint.position, got, atol=1e-3)
    with pytest.raises(ValueError, match="located"):
        plain.net(mine, torch.tensor([actions().index("lift")]), step, expected[:, :1])
    blind = PerTAMP(PerTAMPConfig(size=16, cameras=("front",), dim=32, latents=8, layers=1, heads=2, patch=8, locate=False))
    save_checkpoint(tmp_path / "blind.safetensors", blind, "pertamp")
    with pytest.raises(DatasetError, match="blind.safetensors"):
        policy.load_policy(trained, locator=tmp_path / "blind.safetensors")


def test_a_refining_locator_anchors_on_its_positions_refined_from_the_full_frames(tiny, trained, tmp_path):
    """With `refine`, the locator's positions are first refined (grounding.refine, from the cameras'
    own resolution): the prediction is the network's on exactly those refined positions."""
    import policy
    from grounding.inputs import from_observation
    from grounding.pertamp import PerTAMP, PerTAMPConfig
    from grounding.refine import RefineConfig, refine_centres, scene_points
    from grounding.models import save_checkpoint
    from planner import Action
    from sim.dataset import EpisodeFile, episode_files
    torch.manual_seed(0)
    grounder = PerTAMP(PerTAMPConfig(size=16, cameras=("front",), dim=32, latents=8, layers=1, heads=2, patch=8))
    save_checkpoint(tmp_path / "g.safetensors", grounder, "pertamp")
    config = RefineConfig(max_shift=1.0, seed=1.0, window=1.0, height=1.0, max_extent=2.0, min_points=1)  # 32 px, untrained
    refining = policy.load_policy(trained, locator=tmp_path / "g.safetensors", refine=config, refine_actions=None)
    with EpisodeFile(episode_files(tiny / "demos")[0]) as ep:
        obs, refs = ep.observation(0), ep.references
    names = list(refs)
    with torch.no_grad():
        where = refining.locator.encode(from_observation(obs, names, refs, 16, ["front"]))["position"]
    cam = obs.cameras["front"]
    points, colours = scene_points([cam.rgb], [cam.depth], [cam.K], [cam.X_WC])
    refined, moved = refine_centres(points, colours, np.stack([refs[n] for n in names]), where[0].double().numpy(), config)
    assert moved.any()
    expected = torch.as_tensor(refined, dtype=where.dtype)[None][:, [names.index("block1"), names.index("marker1")]]
    with torch.no_grad():
        mine = from_observation(obs, ["block1", "marker1"], refs, 16, ["front"])
        want = refining.net(mine, torch.tensor([actions().index("lift")]), torch.tensor([0]), expected)["position"][0].numpy()
    got = refining.predict(obs, Action("lift", "block1", "marker1"), refs, 0).keypoint.position
    assert np.allclose(got, want, atol=1e-4)
    # by default only slide-on's arguments are refined: lift is predicted on the positions as located
    default = policy.load_policy(trained, locator=tmp_path / "g.safetensors", refine=config)
    assert default.refines("slide-on") and not default.refines("lift") and refining.refines("lift")
    located = policy.load_policy(trained, locator=tmp_path / "g.safetensors", refine=None)
    assert not located.refines("slide-on")
    lift = Action("lift", "block1", "marker1")
    assert np.allclose(default.predict(obs, lift, refs, 0).keypoint.position,
                       located.predict(obs, lift, refs, 0).keypoint.position)
    with pytest.raises(ValueError, match="refine_actions"):
        policy.load_policy(trained, locator=tmp_path / "g.safetensors", refine=config, refine_actions=("fly",))
    # asking standing types to stand needs the objects' types, which the executor then gives
    from dataclasses import replace

    from grounding.refine import RISE
    assert policy.load_policy(trained, locator=tmp_path / "g.safetensors").refine.stand == RISE
    standing = policy.load_policy(trained, locator=tmp_path / "g.safetensors", refine=replace(config, stand=RISE),
                                  refine_actions=None)
    assert standing.needs_types and not refining.needs_types and not policy.load_policy(trained).needs_types
    types = {n: n.rstrip("0123456789") for n in names}
    refined, _ = refine_centres(points, colours, np.stack([refs[n] for n in names]), where[0].double().numpy(),
                                standing.refine, [types[n] for n in names])
    expected = torch.as_tensor(refined, dtype=where.dtype)[None][:, [names.index("block1"), names.index("marker1")]]
    with torch.no_grad():
        want = standing.net(mine, torch.tensor([actions().index("lift")]), torch.tensor([0]), expected)["position"][0].numpy()
    assert np.allclose(standing.predict(obs, lift, refs, 0, types=types).keypoint.position, want, atol=1e-4)


@pytest.fixture(scope="module")
def whole(tiny, tmp_path_factory):
    """A tiny whole-scene policy (every object a slot) trained briefly on the tiny dataset."""
    out = tmp_path_factory.mktemp("whole")
    n = len(policy_samples(FrameCache(tiny / "cache")))
    cfg = TrainConfig(batch=n, lr=3e-3, eval_every=100, val_fraction=0.0, augment=False, balance_actions=False)
    train(str(tiny / "cache"), str(out), 10, cfg, PolicyConfig(encoder_config=TINY, dim=64, whole_scene=True),
          progress=False, max_steps=150, threads=1)
    return out / "last.safetensors"


def test_whole_scene_batches_give_every_object_and_say_which_are_the_arguments(tiny):
    cache = FrameCache(tiny / "cache")
    plain, whole = Batches(cache, ("front",), 16), Batches(cache, ("front",), 16, whole_scene=True)
    s = whole.samples
    rows = np.flatnonzero(s.action == actions().index("lift"))[:3]
    _, a, *_ , ta = plain.get(rows)
    order, b, *_, tb = whole.get(rows)
    objects = cache.episodes[0]["objects"]
    assert b["references"].shape[1] == len(objects) >= 2 and (b["count"] == len(objects)).all()
    assert torch.equal(b["arguments"], torch.from_numpy(s.slots[order]))
    args = b["arguments"][0]
    assert torch.equal(b["references"][:, args], a["references"])                  # the same reference images
    assert torch.allclose(tb["positions"][:, args], ta["positions"])
    for k, j in enumerate(args.tolist()):                                           # masks: slot j + 1 there
        assert torch.equal(tb["masks"] == j + 1, ta["masks"] == k + 1)


def test_a_whole_scene_policy_learns_and_predicts_the_same_whatever_the_object_order(tiny, whole):
    import policy
    from grounding.inputs import from_observation
    from planner import Action
    from sim.dataset import EpisodeFile, episode_files
    net, _ = load_checkpoint(whole)
    assert net.config.whole_scene
    batches = Batches.of(FrameCache(tiny / "cache"), net)
    m = metrics(net, batches, np.arange(len(batches.samples)), "cpu", TrainConfig())
    assert m["translation_m"] < 0.05 and m["gripper_acc"] == 1.0, m
    learned = policy.load_policy(whole)
    with EpisodeFile(episode_files(tiny / "demos")[0]) as ep:
        obs, refs = ep.observation(0), ep.references
    action = Action("lift", "block1", "marker1")
    got = learned.predict(obs, action, refs, 0).keypoint.position
    backwards = dict(reversed(list(refs.items())))
    assert np.allclose(learned.predict(obs, action, backwards, 0).keypoint.position, got, atol=1e-4)
    names = list(refs)
    scene = from_observation(obs, names, refs, 16, ["front"])
    with torch.no_grad():
        direct = net({**scene, "arguments": torch.tensor([[names.index("block1"), names.index("marker1")]])},
                     torch.tensor([actions().index("lift")]), torch.tensor([0]))["position"][0].numpy()
        assert np.allclose(direct, got, atol=1e-4)
        with pytest.raises(ValueError, match="arguments"):
            net(scene, torch.tensor([actions().index("lift")]), torch.tensor([0]))
        with pytest.raises(ValueError, match="arguments"):
            net({**scene, "arguments": torch.tensor([[len(names), -1]])}, torch.tensor([0]), torch.tensor([0]))
    # only the arguments' references: the other objects are not there to tell them apart, but it runs
    assert np.isfinite(learned.predict(obs, action, {n: refs[n] for n in ("block1", "marker1")}, 0).keypoint.position).all()


def test_a_whole_scene_policy_with_a_locator_anchors_on_the_grounders_positions_of_every_object(tiny, whole, tmp_path):
    import policy
    from grounding.inputs import from_observation
    from grounding.pertamp import PerTAMP, PerTAMPConfig
    from grounding.models import save_checkpoint
    from planner import Action
    from sim.dataset import EpisodeFile, episode_files
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "g.safetensors", PerTAMP(PerTAMPConfig(size=16, cameras=("front",), dim=32, latents=8,
                                                                       layers=1, heads=2, patch=8)), "pertamp")
    located = policy.load_policy(whole, locator=tmp_path / "g.safetensors")
    with EpisodeFile(episode_files(tiny / "demos")[0]) as ep:
        obs, refs = ep.observation(0), ep.references
    names = list(refs)
    scene = from_observation(obs, names, refs, 16, ["front"])
    with torch.no_grad():
        where = located.locator.encode(scene)["position"]
        want = located.net({**scene, "arguments": torch.tensor([[names.index("block1"), names.index("marker1")]])},
                           torch.tensor([actions().index("lift")]), torch.tensor([0]), where)["position"][0].numpy()
    got = located.predict(obs, Action("lift", "block1", "marker1"), refs, 0).keypoint.position
    assert np.allclose(got, want, atol=1e-4)
    assert not np.allclose(policy.load_policy(whole).predict(obs, Action("lift", "block1", "marker1"), refs, 0).keypoint.position,
                           got, atol=1e-3)


def test_fine_tuning_widens_a_one_hypothesis_policy(tiny, tmp_path):
    n = len(policy_samples(FrameCache(tiny / "cache")))
    cfg = TrainConfig(batch=n, lr=3e-3, eval_every=100, val_fraction=0.0, augment=False, balance_actions=False)
    train(str(tiny / "cache"), str(tmp_path / "one"), 10, cfg, PolicyConfig(encoder_config=TINY, dim=64),
          progress=False, max_steps=5, threads=1)
    train(str(tiny / "cache"), str(tmp_path / "two"), 10, cfg, PolicyConfig(hypotheses=2), progress=False,
          max_steps=5, threads=1, init=str(tmp_path / "one" / "last.safetensors"))
    net, info = load_checkpoint(tmp_path / "two" / "last.safetensors")
    assert net.config.hypotheses == 2 and net.config.dim == 64 and info["init"].endswith("last.safetensors")


def test_fine_tuning_into_pair_and_object_frames_with_yaw_targets_of_fixtures_only(tiny, trained, tmp_path):
    from policy.train.trainer import YAW_TYPES, yaw_loss
    from sim.objects import KINDS
    assert YAW_TYPES <= {k.pddl_type for k in KINDS.values() if not k.movable}
    cache = FrameCache(tiny / "cache")
    n = len(policy_samples(cache))
    cfg = TrainConfig(batch=n, lr=3e-3, eval_every=100, val_fraction=0.0, augment=False, balance_actions=False)
    train(str(tiny / "cache"), str(tmp_path / "framed"), 10, cfg, PolicyConfig(pair_frame=True, object_frames=True),
          progress=False, max_steps=5, threads=1, init=str(trained))
    net, _ = load_checkpoint(tmp_path / "framed" / "last.safetensors")
    assert net.config.pair_frame and net.config.object_frames
    _, scene, action, step, targets = Batches.of(cache, net).get(np.arange(n))
    assert not targets["yaw_known"].any()                  # a block and a marker (round): no yaw shows
    assert torch.allclose(targets["yaw"].norm(dim=-1), torch.ones(targets["yaw"].shape[:2]), atol=1e-5)
    out = net(scene, action, step)
    assert torch.isfinite(out["position"]).all() and out["yaw"].shape == (n, 2, 2)
    yaw = torch.tensor([[[1.0, 0.0], [0.0, 2.0]]])         # unnormalised (cos, sin): 0 and 90 degrees
    t = {"yaw": torch.tensor([[[1.0, 0.0], [1.0, 0.0]]]), "yaw_known": torch.tensor([[True, False]])}
    assert float(yaw_loss(yaw, t)) == 0.0                  # the wrong one is not known
    t["yaw_known"] = torch.tensor([[True, True]])
    assert abs(float(yaw_loss(yaw, t)) - 1.0) < 1e-6       # (0 + 2) / 2


def test_dataset_losses_of_a_policy_with_object_frames(tiny, trained):
    from policy.model import extend_head
    net, _ = load_checkpoint(trained)
    losses = dataset_losses(extend_head(net, object_frames=True).eval(), tiny / "cache")
    assert set(losses) == {"pick", "lift"} and all("yaw_deg" not in v for v in losses.values())   # no fixture's yaw shows


def test_precise_anchors_are_the_true_positions_of_their_actions_only():
    """`TrainConfig.precise_anchors`: the named actions' samples anchor on their arguments' true
    positions plus seeded noise, the others keep the encoder's own (NaN); none named, no `located`."""
    from policy.train.trainer import precise_anchors
    names = actions()
    action = torch.tensor([names.index("slide-on"), names.index("pick")])
    true = torch.tensor([[[0.5, 0.1, 0.02], [0.3, -0.1, 0.0]], [[0.4, 0.2, 0.03], [0.0, 0.0, 0.0]]])
    targets = {"positions": true}
    cfg = TrainConfig(precise_anchors=["slide-on"], precise_anchor_noise=0.003)
    assert cfg.precise_anchors == ("slide-on",)
    got = precise_anchors(action, targets, cfg, 7)
    assert torch.isnan(got[1]).all() and not torch.isnan(got[0]).any()
    assert 0 < (got[0] - true[0]).abs().max() < 0.02
    assert torch.equal(got[0], precise_anchors(action, targets, cfg, 7)[0])        # seeded by the step
    assert not torch.equal(got[0], precise_anchors(action, targets, cfg, 8)[0])
    assert torch.equal(precise_anchors(action, targets, TrainConfig(precise_anchors=("slide-on",), precise_anchor_noise=0.0),
                                       0)[0], true[0])
    assert precise_anchors(action, targets, TrainConfig(), 0) is None
    assert precise_anchors(action[1:], {"positions": true[1:]}, cfg, 0) is None  # no such sample in the batch
    with pytest.raises(ValueError, match="precise_anchors"):
        TrainConfig(precise_anchors=("fly",))


def test_a_tiny_policy_trains_with_precise_anchors(tiny, tmp_path):
    cfg = TrainConfig(batch=4, eval_every=2, val_observations=4, precise_anchors=("lift",))
    result = train(str(tiny / "cache"), str(tmp_path), 10, cfg, POLICY, progress=False, max_steps=3, threads=1)
    assert result["step"] == 3 and np.isfinite(result["val"]["loss"])
    assert load_checkpoint(tmp_path / "last.safetensors")[1]["train"]["precise_anchors"] == ["lift"]
    # and resumes with it (the JSON list reads back as the tuple)
    again = train(str(tiny / "cache"), str(tmp_path), 10, cfg, POLICY, resume=True, progress=False, max_steps=4, threads=1)
    assert again["step"] == 4
