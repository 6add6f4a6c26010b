"""benchmarks/locator_stand.py: where the committed grounder, as the policy's locator, puts every object."""
GROUNDER = "grounding/checkpoints/grounder.safetensors"


def test_a_cyan_block_located_on_its_teal_pad_is_found_where_it_stands(load_script):
    """Validation seed 5,000,205: the grounder puts the block 13 cm off, on the pad; refining as in session 26
    keeps it there; asking standing kinds to stand finds it (the diagnosis of docs/policy/locator_stand.md)."""
    import torch

    from grounding.train import load_checkpoint
    m = load_script("locator_stand")
    torch.set_num_threads(1)
    locator, _ = load_checkpoint(GROUNDER, "cpu")
    objects = {o["name"]: o for o in m.trial_errors(locator.eval(), "slide_block_to_target", 5_000_205)}
    assert (objects["block1"]["kind"], objects["block1"]["colour"], objects["pad1"]["colour"]) == ("block", "cyan", "teal")
    located, refined, standing = objects["block1"]["errors"]
    assert located > 0.08 and refined > 0.08 and standing < 0.01
    assert objects["pad1"]["errors"][2] < 0.01


def test_the_table_per_type_and_the_objects_far_off(load_script):
    m = load_script("locator_stand")
    trials = [(0, 5, [{"name": "block1", "kind": "block", "colour": "blue", "errors": [0.12, 0.11, 0.002]},
                      {"name": "pad1", "kind": "pad", "colour": "navy", "errors": [0.01, 0.003, 0.003]}]),
              (1, 6, [{"name": "block1", "kind": "block", "colour": "red", "errors": [0.01, 0.002, 0.002]}])]
    text = m.markdown(trials, 0.05, "cmd", "slide_block_to_target")
    assert "2 episode starts, 3 objects" in text and "Regenerate: `cmd`" in text
    assert "| block | 2 | 6.5 / 10.9 / 1 | 5.6 / 9.9 / 1 | 0.2 / 0.2 / 0 |" in text
    assert "- 0 (5): block1 (block), blue: 12.0, 11.0, 0.2" in text and "pad1 (pad), navy" not in text


def test_bad_arguments_are_named(load_script, capsys):
    m = load_script("locator_stand")
    assert m.main(["--task", "fly"]) == 2 and "--task" in capsys.readouterr().err
    assert m.main(["--locator", "nope.safetensors"]) == 2 and "nope.safetensors" in capsys.readouterr().err
