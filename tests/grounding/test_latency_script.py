"""benchmarks/grounding_latency.py: a whole state grounded, timed with the parts head, refined only, and as located."""


def test_latency_rows_with_and_without_refined_centres(load_script, tmp_path, capsys):
    script = load_script("grounding_latency")
    out = tmp_path / "lat.md"
    assert script.main(["--repeats", "2", "--kinds", "block,cup", "--out", str(out)]) == 0
    text = out.read_text()
    assert "| refined + parts head (what --grounding learned does) |" in text      # the committed head beside it
    assert "| refined |" in text and "| as located |" in text
    assert "Regenerate: `python benchmarks/grounding_latency.py --repeats 2" in text
    assert script.main(["--repeats", "0"]) == 2
    assert "--repeats" in capsys.readouterr().err


def test_one_pass_per_atom_gives_the_one_pass_probabilities(load_script, tmp_path):
    """The thesis's decoding (the network once per atom), the ablation's latency row, is the same
    function as decoding every atom from one encoding: only slower."""
    script = load_script("grounding_latency")
    from grounding.grounder import load_grounder
    from sim.cameras import CameraConfig
    from sim.references import canonical_views
    from sim.scene import random_scene
    from sim.world import World, WorldConfig
    scene = random_scene(3, ("block", "cup"))
    obs = World(scene, WorldConfig(cameras=CameraConfig())).observe()
    objects = {o.name: o.pddl_type for o in scene.objects}
    refs = dict(canonical_views(scene))
    joint = load_grounder("grounding/checkpoints/grounder.safetensors", rules=(), refine=None)
    one = joint.ground(obs, objects, refs)
    each = script.PerAtom(joint).ground(obs, objects, refs)
    assert each.keys() == one.keys() and len(one) > 10
    assert max(abs(each[a] - one[a]) for a in one) < 1e-4
    out = tmp_path / "lat.md"
    assert script.main(["--repeats", "1", "--per-atom-repeats", "1", "--kinds", "block,cup", "--out", str(out)]) == 0
    assert "| one forward pass per atom (the thesis's decoding), as located, no rules |" in out.read_text()
