"""benchmarks/monitor_errors.py: the effects monitor's verdicts on the policy's first attempts."""


def test_a_first_attempt_is_judged_by_the_grounder_on_its_add_effects(load_script):
    errors = load_script("monitor_errors")
    m = errors
    trial = m.run_trial((0, "slide_block_to_target", "slide-on", 5_000_000, m.POLICY, m.FINE, m.LOCATOR))
    assert trial["seed"] == 5_000_000 and isinstance(trial["success"], bool)
    assert set(trial["p"]) == {"(on block1 pad1)", "(above block1 pad1)"}
    assert all(0.0 <= v <= 1.0 for v in trial["p"].values())
    assert set(trial["unseen"]) <= {"block1"} and set(trial["rises"]) == {"block1"}   # the pad is flat: never asked


def test_the_table_counts_missed_failures_and_retried_successes_per_threshold(load_script):
    m = load_script("monitor_errors")
    trials = [{"trial": 0, "seed": 1, "success": True, "p": {"(on a b)": 0.6}, "unseen": []},
              {"trial": 1, "seed": 2, "success": False, "p": {"(on a b)": 0.8, "(above a b)": 0.4}, "unseen": []},
              {"trial": 2, "seed": 3, "success": False, "p": {"(on a b)": 0.95}, "unseen": ["a"], "rises": {"a": 0.002}},
              {"trial": 3, "seed": None, "success": None, "p": {}, "unseen": []}]
    assert m.judged_done(trials[0], 0.5) and not m.judged_done(trials[1], 0.5)   # every effect must pass
    assert m.judged_done(trials[2], 0.5, seen=False) and not m.judged_done(trials[2], 0.5)   # and a seen a
    text = m.markdown(trials, [0.5, 0.9], "cmd", "slide-on", 1)
    assert "| 0.5 | probabilities only | 1/2 | 0/1 |" in text and "| 0.9 | probabilities only | 1/2 | 1/1 |" in text
    assert "| 0.5 | seen standing too | 0/2 | 0/1 |" in text and "| 0.9 | seen standing too | 0/2 | 1/1 |" in text
    assert "3 trials" in text and "Regenerate: `cmd`" in text and "- 1 (seed 2): (on a b) 0.80, (above a b) 0.40" in text
    assert "- 2 (seed 3): (on a b) 0.95; not seen: a" in text
    assert "in the failed attempts (cm; `grounding.refine.RISE` is 1): lowest 0.2; median 0.2 of 1." in text


def test_bad_arguments_are_named(load_script, capsys):
    m = load_script("monitor_errors")
    assert m.main(["--thresholds", "0.5,1.2"]) == 2
    assert "--thresholds" in capsys.readouterr().err
    assert m.main(["--action", "fly"]) == 2
    assert "--action" in capsys.readouterr().err
    assert m.main(["--locator", "nope.safetensors"]) == 2
    assert "nope.safetensors" in capsys.readouterr().err
