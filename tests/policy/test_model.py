"""KeypointNet: shapes for arity 1 and 2, masking of a missing argument, rotations, size,
checkpoints and bad files."""
from common.checkpoints import CheckpointError
import pytest
import torch

from policy.model import KeypointNet, PolicyConfig, actions, gram_schmidt, parameter_count, rotation_error_deg
from policy.model import load_checkpoint, save_checkpoint

TINY = {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2, "patch": 8}
TINY_PERTAMP = {"size": 16, "cameras": ["front"], "dim": 32, "latents": 8, "layers": 1, "heads": 2, "patch": 8}


def _scene(B=2, C=1, S=16, N=2):
    g = torch.Generator().manual_seed(0)
    return {"rgb": torch.rand(B, C, 3, S, S, generator=g), "depth": torch.rand(B, C, 1, S, S, generator=g) + 0.5,
            "xyz": torch.rand(B, C, 3, S, S, generator=g), "robot": torch.rand(B, 8, generator=g),
            "ee": torch.rand(B, 3, generator=g), "references": torch.rand(B, N, 3, 32, 32, generator=g),
            "count": torch.tensor([2, 1][:B])}


def _inputs(B=2):
    return torch.tensor([actions().index("put-on"), actions().index("pick")][:B]), torch.tensor([1, 20][:B])


@pytest.mark.parametrize("encoder, options", [("ootamp", TINY), ("pertamp", TINY_PERTAMP)])
@pytest.mark.parametrize("translation", ["anchored", "regress"])
def test_shapes_for_arity_one_and_two_and_a_masked_second_argument(encoder, options, translation):
    torch.manual_seed(0)
    net = KeypointNet(PolicyConfig(encoder=encoder, encoder_config=options, translation=translation, dim=32)).eval()
    scene = _scene()
    action, step = _inputs()
    out = net(scene, action, step)
    assert out["position"].shape == (2, 3) and out["rotation"].shape == (2, 3, 3)
    assert out["gripper"].shape == out["done"].shape == (2,)
    assert torch.allclose(out["rotation"] @ out["rotation"].transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(out["rotation"]), torch.ones(2), atol=1e-5)
    # observation 2 has one argument: its second reference slot changes nothing
    other = dict(scene, references=scene["references"].clone())
    other["references"][1, 1] = 0.0
    again = net(other, action, step)
    for k in ("position", "rotation", "gripper", "done"):
        assert torch.allclose(again[k][1], out[k][1], atol=1e-5), k
    if translation == "anchored":
        w = out["anchors"]
        assert torch.allclose(w.sum(-1), torch.ones(2)) and w[1, 1] == 0.0      # no second argument anchor
        assert (out["position"] >= -0.3 - 1e-5).all() and (out["position"] <= 1.3 + 1e-5).all()
    # a batch of arity 1 only (one reference slot) works too
    one = dict(scene, references=scene["references"][:, :1], count=torch.tensor([1, 1]))
    assert torch.isfinite(net(one, action, step)["position"]).all()


@pytest.mark.parametrize("translation", ["anchored", "regress"])
def test_hypotheses_give_one_keypoint_per_hypothesis_and_the_chosen_one(translation):
    torch.manual_seed(0)
    net = KeypointNet(PolicyConfig(encoder_config=TINY, translation=translation, dim=32, hypotheses=3)).eval()
    out = net(_scene(), *_inputs())
    assert out["positions"].shape == (2, 3, 3) and out["rotations"].shape == (2, 3, 3, 3) and out["choice"].shape == (2, 3)
    best = out["choice"].argmax(-1)
    for b in range(2):
        assert torch.equal(out["position"][b], out["positions"][b, best[b]])
        assert torch.equal(out["rotation"][b], out["rotations"][b, best[b]])
    assert not torch.allclose(out["positions"][:, 0], out["positions"][:, 1])        # they differ
    one = KeypointNet(PolicyConfig(encoder_config=TINY, dim=32)).eval()
    assert "positions" not in one(_scene(), *_inputs()) and one.choice is None       # K = 1: as before
    with pytest.raises(ValueError, match="hypotheses"):
        PolicyConfig(hypotheses=0)


@pytest.mark.parametrize("translation", ["anchored", "regress"])
def test_widening_a_trained_policy_keeps_its_first_hypothesis_and_perturbs_the_new_ones(translation):
    from policy.model import extend_head
    torch.manual_seed(0)
    net = KeypointNet(PolicyConfig(encoder_config=TINY, translation=translation, dim=32)).eval()
    before = net(_scene(), *_inputs())
    wide = extend_head(net, 3, seed=1)
    assert wide.config.hypotheses == 3 and not wide.training
    out = wide(_scene(), *_inputs())
    assert torch.allclose(out["positions"][:, 0], before["position"], atol=1e-6)
    assert torch.allclose(out["rotations"][:, 0], before["rotation"], atol=1e-6)
    for k in ("gripper", "done"):
        assert torch.equal(out[k], before[k])
    gap = (out["positions"][:, 1:] - out["positions"][:, :1]).norm(dim=-1)
    assert (gap > 0).all() and (gap < 0.05).all()          # near copies, apart enough to split
    assert torch.equal(extend_head(net, 3, seed=1)(_scene(), *_inputs())["positions"], out["positions"])
    with pytest.raises(ValueError, match="at least"):
        extend_head(wide, 2)


def test_the_heading_offset_starts_at_zero_and_turns_with_the_hand():
    """Extended with a heading offset, a trained policy predicts what it did; the offset itself is
    in the hand's heading frame: the hand turned a quarter about the vertical turns it with it."""
    import math
    from policy.model import extend_head, heading_frame
    torch.manual_seed(0)
    net = KeypointNet(PolicyConfig(encoder_config=TINY, dim=32)).eval()
    scene = _scene()
    turn = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])            # a quarter about z
    hand = torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])            # pointing down
    scene["ee_rotation"] = hand.expand(2, 3, 3).clone()
    ext = extend_head(net, heading_offset=True)
    assert ext.config.heading_offset and torch.equal(ext(scene, *_inputs())["position"], net(scene, *_inputs())["position"])
    with torch.no_grad():
        ext.heading.bias.copy_(torch.tensor([0.2, 0.0, 0.0]))             # 0.3 tanh(0.2): along the hand's y axis
    a = ext(scene, *_inputs())["position"] - net(scene, *_inputs())["position"]
    assert torch.allclose(a, torch.tensor([0.0, -0.3 * math.tanh(0.2), 0.0]).expand(2, 3), atol=1e-5)
    scene["ee_rotation"] = (turn @ hand).expand(2, 3, 3).clone()
    b = ext(scene, *_inputs())["position"] - net(scene, *_inputs())["position"]
    assert torch.allclose(b, torch.tensor([0.3 * math.tanh(0.2), 0.0, 0.0]).expand(2, 3), atol=1e-5)
    frame = heading_frame(turn[None])[0]                                   # x: the hand's y axis, horizontal
    assert torch.allclose(frame[:, 0], turn[:, 1]) and torch.allclose(frame @ frame.T, torch.eye(3), atol=1e-6)
    del scene["ee_rotation"]
    with pytest.raises(ValueError, match="ee_rotation"):
        ext(scene, *_inputs())
    with pytest.raises(ValueError, match="anchored"):
        PolicyConfig(translation="regress", heading_offset=True)


def test_the_pair_frame_starts_at_zero_and_turns_with_the_arguments():
    """Extended with a pair frame, a trained policy predicts what it did; its offset and rotation
    columns are in the frame from the second argument to the first (the located positions, as at
    inference), and a row without a second argument gets none of them."""
    import math
    from policy.model import extend_head, pair_frame
    torch.manual_seed(0)
    net = KeypointNet(PolicyConfig(encoder_config=TINY, dim=32)).eval()
    scene, (action, step) = _scene(), _inputs()
    located = torch.tensor([[[0.5, 0.1, 0.02], [0.3, 0.1, 0.0]], [[0.4, -0.2, 0.02], [0.0, 0.0, 0.0]]])
    ext = extend_head(net, pair_frame=True)
    assert ext.config.pair_frame
    assert torch.equal(ext(scene, action, step, located)["position"], net(scene, action, step, located)["position"])
    with torch.no_grad():
        ext.pair.bias.copy_(torch.tensor([0.2, 0.0, 0.0, 0, 0, 0, 0, 0, 0]))      # 0.3 tanh(0.2) along +x
    gap = ext(scene, action, step, located)["position"] - net(scene, action, step, located)["position"]
    assert torch.allclose(gap[0], torch.tensor([0.3 * math.tanh(0.2), 0.0, 0.0]), atol=1e-5)    # second -> first: +x
    assert torch.allclose(gap[1], torch.zeros(3), atol=1e-6)                                     # one argument
    turned = located.clone()
    turned[0, 1] = torch.tensor([0.5, -0.1, 0.0])                                               # now second -> first: +y
    gap = ext(scene, action, step, turned)["position"] - net(scene, action, step, turned)["position"]
    assert torch.allclose(gap[0], torch.tensor([0.0, 0.3 * math.tanh(0.2), 0.0]), atol=1e-5)
    with torch.no_grad():                                  # rotation from the pair frame's columns alone
        ext.rotation.weight.zero_(), ext.rotation.bias.zero_()
        ext.pair.bias.copy_(torch.tensor([0.0, 0, 0, 0, 1, 0, 1, 0, 0]))
    R = ext(scene, action, step, turned)["rotation"][0]
    frame, has = pair_frame(turned[:, 0], turned[:, 1])
    assert has.tolist() == [1.0, 1.0] and torch.allclose(frame[0][:, 0], torch.tensor([0.0, 1, 0]))
    assert torch.allclose(R[:, 0], frame[0][:, 1], atol=1e-5) and torch.allclose(R[:, 1], frame[0][:, 0], atol=1e-5)
    assert pair_frame(turned[:, 0], turned[:, 0])[1].tolist() == [0.0, 0.0]      # on top of each other: undefined
    with pytest.raises(ValueError, match="pair frame"):
        extend_head(ext, pair_frame=False)
    with pytest.raises(ValueError, match="anchored"):
        PolicyConfig(translation="regress", pair_frame=True)


def test_object_frames_start_at_zero_and_turn_with_each_argument_s_yaw():
    """Extended with object frames, a trained policy predicts what it did; an offset in the first
    argument's frame turns with the yaw its yaw head reads, and a missing second argument adds none."""
    import math
    from policy.model import extend_head
    torch.manual_seed(0)
    net = KeypointNet(PolicyConfig(encoder_config=TINY, dim=32)).eval()
    scene, (action, step) = _scene(), _inputs()
    ext = extend_head(net, object_frames=True)
    assert ext.config.object_frames
    before, out = net(scene, action, step), ext(scene, action, step)
    assert torch.equal(out["position"], before["position"]) and torch.equal(out["rotation"], before["rotation"])
    assert out["yaw"].shape == (2, 2, 2)
    yaw = math.radians(30)
    with torch.no_grad():
        ext.yaw.weight.zero_()
        ext.yaw.bias.copy_(torch.tensor([math.cos(yaw), math.sin(yaw)]))
        bias = torch.zeros(2, 9)
        bias[0, 0] = 0.2                                   # the first argument's frame: 0.3 tanh(0.2) along its x
        bias[1, 1] = 0.2                                   # the second's: along its y
        ext.frames.bias.copy_(bias.flatten())
    gap = ext(scene, action, step)["position"] - before["position"]
    r = 0.3 * math.tanh(0.2)
    first = torch.tensor([math.cos(yaw), math.sin(yaw), 0.0]) * r
    second = torch.tensor([-math.sin(yaw), math.cos(yaw), 0.0]) * r
    assert torch.allclose(gap[0], first + second, atol=1e-5)       # two arguments
    assert torch.allclose(gap[1], first, atol=1e-5)                # one argument: no second frame
    assert torch.equal(extend_head(net, object_frames=True).yaw.weight, extend_head(net, object_frames=True).yaw.weight)
    with pytest.raises(ValueError, match="object frames"):
        extend_head(ext, object_frames=False)


def test_step_input_switch_and_config_validation():
    net = KeypointNet(PolicyConfig(encoder_config=TINY, step_input=False, dim=32)).eval()
    action, _ = _inputs()
    a = net(_scene(), action, torch.tensor([0, 0]))["position"]
    assert torch.equal(a, net(_scene(), action, torch.tensor([3, 5]))["position"])
    assert PolicyConfig(encoder_config={"size": 16}) == PolicyConfig(encoder_config='{"size": 16}')
    hash(PolicyConfig())
    for bad in ({"translation": "pointing"}, {"encoder": "resnet"}, {"max_steps": 0}, {"encoder_config": "[1]"}):
        with pytest.raises(ValueError):
            PolicyConfig(**bad)


def test_gram_schmidt_and_rotation_error():
    R = gram_schmidt(torch.randn(100, 6, generator=torch.Generator().manual_seed(0)))
    assert torch.allclose(R.transpose(1, 2) @ R, torch.eye(3).expand(100, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(100), atol=1e-5)
    assert torch.allclose(gram_schmidt(torch.tensor([2.0, 0, 0, 1, 3, 0])), torch.eye(3))
    z = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])      # 90 degrees about z
    assert rotation_error_deg(torch.eye(3), z).item() == pytest.approx(90.0, abs=1e-3)


def test_default_size_is_small():
    net = KeypointNet(PolicyConfig())
    assert parameter_count(net) <= 1_000_000
    assert net.cameras == ("front", "left_shoulder", "right_shoulder", "wrist") and net.size == 64


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    torch.manual_seed(1)
    net = KeypointNet(PolicyConfig(encoder_config=TINY, dim=32)).eval()
    save_checkpoint(tmp_path / "p.safetensors", net, extra={"note": 1})
    back, info = load_checkpoint(tmp_path / "p.safetensors")
    assert info["note"] == 1 and back.config == net.config
    action, step = _inputs()
    a, b = net(_scene(), action, step), back(_scene(), action, step)
    for k in ("position", "rotation", "gripper", "done"):
        assert torch.equal(a[k], b[k])
    assert (tmp_path / "p.safetensors").stat().st_size < 30e6
    (tmp_path / "bad.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match=r"bad\.safetensors"):
        load_checkpoint(tmp_path / "bad.safetensors")
    from grounding.ootamp import OOTAMP, OOTAMPConfig
    from grounding.models import save_checkpoint as save_grounder
    save_grounder(tmp_path / "g.safetensors", OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",)})), "ootamp")
    with pytest.raises(CheckpointError, match=r"g\.safetensors: a grounding checkpoint"):
        load_checkpoint(tmp_path / "g.safetensors")
    from safetensors.torch import save_file
    save_file({"x": torch.zeros(1)}, str(tmp_path / "foreign.safetensors"))
    with pytest.raises(CheckpointError, match=r"foreign\.safetensors: not a tampil policy checkpoint"):
        load_checkpoint(tmp_path / "foreign.safetensors")
    with pytest.raises(CheckpointError, match=r"missing\.safetensors: no such policy checkpoint"):
        load_checkpoint(tmp_path / "missing.safetensors")
    import policy
    with pytest.raises(CheckpointError, match=r"g\.safetensors"):
        policy.load_executor(tmp_path / "g.safetensors")


def test_a_located_row_of_nan_keeps_the_encoders_own_positions():
    """`located` NaN in a row (training's `precise_anchors` for the other actions): that row is
    predicted on the encoder's own positions, exactly as without `located`; the other rows on theirs."""
    torch.manual_seed(0)
    net = KeypointNet(PolicyConfig(encoder_config=TINY, dim=32, pair_frame=True)).eval()
    scene, (action, step) = _scene(), _inputs()
    own = net(scene, action, step)["position"]
    located = torch.full((2, 2, 3), float("nan"))
    assert torch.equal(net(scene, action, step, located)["position"], own)
    located[0] = torch.tensor([[0.5, 0.1, 0.02], [0.3, 0.1, 0.0]])
    mixed = net(scene, action, step, located)["position"]
    assert torch.equal(mixed[1], own[1]) and not torch.allclose(mixed[0], own[0])
    assert torch.equal(mixed[0], net(scene, action, step, located[[0, 0]])["position"][0])
