"""benchmarks/grounding_localisation.py: located-centre errors and left/front errors against the dead band."""
import numpy as np
import torch

from grounding.train.cache import CacheConfig, FrameCache, build
from grounding.pertamp import PerTAMP, PerTAMPConfig
from grounding.models import save_checkpoint


def test_tiny_grounder_errors_per_axis_and_dead_band_bins(tiny_demos, tmp_path, load_script, capsys):
    script = load_script("grounding_localisation")
    build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=16, cameras=("front",)), progress=False)
    torch.manual_seed(0)
    model = PerTAMP(PerTAMPConfig(size=16, cameras=("front",), dim=32, latents=8, layers=1, heads=2, patch=8)).eval()
    cache = FrameCache(tmp_path / "cache")
    index = np.arange(len(cache))
    result = script.localisation(model, cache, index)
    n_obj = sum(len(cache.episodes[cache.episode_of(m)]["objects"]) for m in index)
    assert all(len(e) == n_obj for e in result["axes"].values())
    assert all(np.isfinite(e).all() for e in result["axes"].values())
    for name in ("left", "front"):
        r = result[name]
        assert len(r["wrong"]) == len(r["distance"]) == len(r["pair_error"]) > 0
        assert (r["distance"] >= 0).all()
    text = script.markdown(result, "t", "cmd")
    for name in ("left", "front"):          # the bins partition the atoms
        block = text.split(f"\n{name}: ")[1].split("\n\n")[1]
        counts = [int(row.split("|")[2]) for row in block.splitlines()[2:]]
        assert sum(counts) == len(result[name]["wrong"])
    ck = tmp_path / "g.safetensors"
    save_checkpoint(ck, model, "pertamp")
    out = tmp_path / "loc.md"
    assert script.main([str(ck), "--data", str(tmp_path / "cache"), "--observations", "5", "--out", str(out)]) == 0
    assert "| located | x |" in out.read_text() and "Regenerate: `python benchmarks/grounding_localisation.py" in out.read_text()
    again = script.localisation(model, cache, index, frames=cache)                  # its own frames, at 16 px
    refined = again["refined"]
    assert all(len(refined[k]) == n_obj and np.isfinite(refined[k]).all() for k in "xyz")
    assert np.array_equal(refined["z"], again["axes"]["z"])                         # the height stays
    assert sum(len(located) for located, _ in again["types"].values()) == n_obj      # every object under its kind
    assert "| kind | objects |" in script.markdown(again, "t", "cmd")
    assert script.main([str(tmp_path / "none.safetensors"), "--data", str(tmp_path / "cache")]) == 2
    assert "none.safetensors" in capsys.readouterr().err
