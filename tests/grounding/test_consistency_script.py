"""benchmarks/grounding_consistency.py: rule sets, refined centres and other refinement settings, side by side."""
import torch

from grounding.train.cache import CacheConfig, build
from grounding.pertamp import PerTAMP, PerTAMPConfig
from grounding.models import save_checkpoint


def test_rows_for_each_rule_set_and_refinement(tiny_demos, tmp_path, load_script, capsys):
    script = load_script("grounding_consistency")
    cache = build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=16, cameras=("front",)), progress=False)
    torch.manual_seed(0)
    model = PerTAMP(PerTAMPConfig(size=16, cameras=("front",), dim=32, latents=8, layers=1, heads=2, patch=8)).eval()
    ck = tmp_path / "g.safetensors"
    save_checkpoint(ck, model, "pertamp")
    out = tmp_path / "rules.md"
    args = [str(ck), "--data", str(cache), "--frames", str(cache), "--rules", "none;default",
            "--refine", 'no retry:{"table_cut": 0, "skip_types": []}', "--out", str(out)]
    assert script.main(args) == 0
    text = out.read_text()
    for row in ("| none |", "| default |", "| default + refined |", "| default + no retry |"):
        assert row in text
    assert "--refine 'no retry:{\"table_cut\": 0, \"skip_types\": []}'" in text      # a command that runs as written
    assert "| refined | " in text.split("did not find")[-1] and "| no retry | " in text.split("did not find")[-1]
    assert script.main(args[:-2] + ["--refine", "x:{\"colour\": 1}"]) == 2
    assert "fields of RefineConfig" in capsys.readouterr().err


def test_a_head_fitted_by_its_cli_beside_the_grounder_gets_its_rows(tiny_demos, tmp_path, load_script):
    from grounding import parts_head
    from grounding.train import fit_head
    cache = build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=16, cameras=("front",)), progress=False)
    torch.manual_seed(0)
    model = PerTAMP(PerTAMPConfig(size=16, cameras=("front",), dim=32, latents=8, layers=1, heads=2, patch=8)).eval()
    ck = tmp_path / "g.safetensors"
    save_checkpoint(ck, model, "pertamp")
    assert fit_head.main([str(ck), "--data", str(cache), "--frames", str(cache), "--epochs", "2", "--members", "2"]) == 0
    head = parts_head.load(parts_head.head_path(ck), ck)
    assert head.config.members == 2 and (tmp_path / "g.head.json").is_file()
    out = tmp_path / "rules.md"
    script = load_script("grounding_consistency")
    assert script.main([str(ck), "--data", str(cache), "--frames", str(cache), "--rules", "default",
                        "--head", f"fitted={parts_head.head_path(ck)}", "--out", str(out)]) == 0
    assert "| default + refined + fitted |" in out.read_text()
    from grounding.evaluate.metrics import main as evaluate
    assert evaluate([str(ck), "--data", str(cache), "--frames", str(cache), "--consistency", "default",
                     "--head", str(parts_head.head_path(ck)), "--out", str(tmp_path / "ev")]) == 0
    assert (tmp_path / "ev" / "metrics.md").is_file()
    assert evaluate([str(ck), "--data", str(cache), "--head", str(parts_head.head_path(ck)), "--out", str(tmp_path / "ev2")]) == 2
