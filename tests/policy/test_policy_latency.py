"""benchmarks/policy_latency.py: the committed policy's prediction times, one row per kind of call."""


def test_latency_rows_for_the_coarse_network_and_each_refined_step(load_script, tmp_path, capsys):
    latency = load_script("policy_latency")
    out = tmp_path / "latency.md"
    assert latency.main(["--repeats", "2", "--out", str(out)]) == 0
    rows = [r for r in out.read_text().splitlines() if r.startswith("| ") and "ms" not in r]
    assert len(rows) == 9 and "first keypoint (refined)" in rows[1] and "a later keypoint (not refined)" in rows[3]
    assert all("located by the grounder" in r for r in rows[4:8])
    assert "effects judged by the grounder (policy.monitor" in rows[8]
    assert "`(slide-on block1 pad1)` in slide_block_to_target" in rows[7] and "refined (grounding.refine)" in rows[7]
    assert all(float(r.split("|")[2]) > 0 for r in rows)
    assert latency.main(["--task", "nope", "--repeats", "1"]) == 2
    assert latency.main(["--repeats", "1", "--locator", "none", "--out", str(out)]) == 0
    assert len([r for r in out.read_text().splitlines() if r.startswith("| ") and "ms" not in r]) == 4
