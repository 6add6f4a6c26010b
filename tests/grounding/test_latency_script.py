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
