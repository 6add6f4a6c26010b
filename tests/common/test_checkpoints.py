"""common.checkpoints: safetensors with a card beside each, verified by its full sha256 at load."""
import hashlib
import json
import os
import shutil
import warnings
from pathlib import Path

import pytest
import torch

from common import checkpoints as C

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = sorted((ROOT / "grounding" / "checkpoints").glob("*.safetensors")) + \
    sorted((ROOT / "policy" / "checkpoints").glob("*.safetensors"))
FORMATS = {"grounder": "tampil-grounder", "pertamp": "tampil-grounder", "ootamp": "tampil-grounder",
           "grounder.head": "tampil-parts-head", "ootamp.head": "tampil-parts-head",
           "policy": "tampil-policy", "fine": "tampil-fine", "locator": "tampil-grounder",
           "locator.head": "tampil-parts-head"}


def state() -> dict:
    g = torch.Generator().manual_seed(7000000)
    return {"w": torch.randn(64, 32, generator=g), "b": torch.arange(32, dtype=torch.int64)}


def one_line_naming(err: pytest.ExceptionInfo, path: Path) -> str:
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{path}:"), message
    return message


def copy_committed(name: str, to: Path) -> Path:
    """grounding/ or policy/checkpoints/NAME.safetensors and its card, copied into `to`."""
    source = next(p for p in COMMITTED if p.name == f"{name}.safetensors")
    shutil.copyfile(source, to / source.name)
    shutil.copyfile(C.card_path(source), C.card_path(to / source.name))
    return to / source.name


def test_card_path_drops_only_the_last_suffix():
    assert C.card_path("a/x.head.safetensors") == Path("a/x.head.json")
    assert C.card_path(Path("grounder.safetensors")) == Path("grounder.json")


def test_round_trip_with_card(tmp_path):
    path = tmp_path / "run" / "m.safetensors"
    C.write(path, state(), {"format": "tampil-test", "config": '{"dim": 4}'}, card={"model": "m", "minutes": 1.5})
    text = C.card_path(path).read_text()
    card = json.loads(text)
    assert list(card) == ["model", "minutes", "sha256"]                  # the order given, the hash added
    assert text == json.dumps(card, indent=1) + "\n"
    assert card["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest() == C.sha256_file(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                                   # a verified file warns of nothing
        loaded, meta = C.read(path, expect_format="tampil-test")
    assert meta == {"format": "tampil-test", "config": '{"dim": 4}'}
    assert loaded.keys() == state().keys() and all(torch.equal(loaded[k], v) for k, v in state().items())
    assert C.verify(path) == card["sha256"]
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]   # no temporary left behind


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.stem)
def test_every_committed_checkpoint_verifies_against_its_own_card(path):
    card = json.loads(C.card_path(path).read_text())
    assert card["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert C.verify(path) == card["sha256"]
        _, meta = C.read(path, expect_format=FORMATS[path.stem])
    assert meta["format"] == FORMATS[path.stem]


def test_every_committed_checkpoint_has_a_card():
    assert {p.stem for p in COMMITTED} == set(FORMATS)
    grounder = json.loads(C.card_path(COMMITTED[0].parent / "grounder.safetensors").read_text())
    pertamp = json.loads(C.card_path(COMMITTED[0].parent / "pertamp.safetensors").read_text())
    assert grounder["copy_of"] == "grounding/checkpoints/pertamp.safetensors"
    assert {k: v for k, v in grounder.items() if k in pertamp} == pertamp      # its command, metrics and hash


def test_flipped_byte_in_the_tensor_data_is_caught_by_the_sha256(tmp_path):
    path = copy_committed("fine", tmp_path)
    data = bytearray(path.read_bytes())
    data[-100] ^= 0x10                                  # a weight near the end: the header is intact
    path.write_bytes(bytes(data))
    from safetensors.torch import load_file
    load_file(str(path))                                # safetensors alone would load other weights
    with pytest.raises(C.CheckpointError) as err:
        C.read(path, expect_format="tampil-fine")
    message = one_line_naming(err, path)
    assert "sha256" in message and str(C.card_path(path)) in message and "corrupted" in message
    with pytest.raises(C.CheckpointError, match="sha256"):
        C.verify(path)


def test_a_file_changed_in_place_after_a_read_is_hashed_again(tmp_path):
    path = copy_committed("grounder.head", tmp_path)
    os.utime(path, (1.7e9, 1.7e9))                      # settled: its hash is cached
    C.read(path)
    with open(path, "r+b") as f:                        # same inode, same size
        f.seek(-8, 2)
        last = f.read(1)
        f.seek(-8, 2)
        f.write(bytes([last[0] ^ 1]))
    with pytest.raises(C.CheckpointError, match="does not match its card"):
        C.read(path)


@pytest.mark.parametrize("with_card", [True, False])
def test_truncated_file(tmp_path, with_card):
    path = copy_committed("grounder.head", tmp_path)
    if not with_card:
        C.card_path(path).unlink()
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(C.CheckpointError) as err:
        C.read(path, what="parts head")
    assert "not a readable safetensors parts head" in one_line_naming(err, path)


def test_not_safetensors_at_all(tmp_path):
    path = tmp_path / "m.safetensors"
    torch.save(state(), path)                           # a pickle under the wrong name
    with pytest.raises(C.CheckpointError) as err:
        C.read(path)
    assert "not a readable safetensors checkpoint" in one_line_naming(err, path)


def test_foreign_format(tmp_path):
    path = tmp_path / "m.safetensors"
    C.write(path, state(), {"format": "tampil-policy"}, card={})
    with pytest.raises(C.CheckpointError) as err:
        C.read(path, what="grounder", expect_format="tampil-grounder")
    assert one_line_naming(err, path) == \
        f"{path}: not a grounder (format 'tampil-policy', expected 'tampil-grounder')"
    C.write(path, state(), {}, card={})
    with pytest.raises(C.CheckpointError, match="format None, expected 'tampil-grounder'"):
        C.read(path, expect_format="tampil-grounder")


@pytest.mark.parametrize("text", ['{"sha256": "ab', "[1, 2]", "\xff\xfe"])
def test_malformed_card_names_the_card(tmp_path, text):
    path = tmp_path / "m.safetensors"
    C.write(path, state(), {"format": "x"})
    card = C.card_path(path)
    card.write_bytes(text.encode("latin-1"))
    with pytest.raises(C.CheckpointError) as err:
        C.read(path)
    message = one_line_naming(err, card)
    assert str(path) in message.split(": ", 1)[1]                  # and the checkpoint it belongs to


@pytest.mark.parametrize("sha", ["cd01270c97a27a71", 12, "z" * 64])
def test_card_with_a_malformed_sha256(tmp_path, sha):
    path = tmp_path / "m.safetensors"
    C.write(path, state(), {})
    C.card_path(path).write_text(json.dumps({"sha256": sha}))
    with pytest.raises(C.CheckpointError) as err:
        C.verify(path)
    assert "64 hex digits" in one_line_naming(err, C.card_path(path))


def test_card_of_another_checkpoint(tmp_path):
    path = copy_committed("ootamp.head", tmp_path)
    shutil.copyfile(COMMITTED[0].parent / "grounder.head.json", C.card_path(path))
    with pytest.raises(C.CheckpointError, match="the card belongs to another checkpoint"):
        C.read(path)


def test_no_card_warns_and_loads(tmp_path):
    path = tmp_path / "runs" / "best.safetensors"
    C.write(path, state(), {"format": "tampil-test"})
    assert not C.card_path(path).exists()
    with pytest.warns(C.UnverifiedCheckpoint) as caught:
        loaded, meta = C.read(path, expect_format="tampil-test")
    assert len(caught) == 1
    assert str(caught[0].message) == f"{path}: no card ({C.card_path(path)}): loading unverified weights"
    assert caught[0].filename == __file__                          # points at the caller of read
    assert torch.equal(loaded["w"], state()["w"]) and meta == {"format": "tampil-test"}


def test_card_without_sha256_warns_and_loads(tmp_path):
    path = tmp_path / "best.safetensors"
    C.write(path, state(), {})
    C.card_path(path).write_text(json.dumps({"command": "python -m x"}, indent=1))
    with pytest.warns(C.UnverifiedCheckpoint, match="records no sha256"):
        loaded, _ = C.read(path)
    assert torch.equal(loaded["b"], state()["b"])


def test_rewriting_without_a_card_leaves_a_stale_card_that_read_refuses(tmp_path):
    path = tmp_path / "m.safetensors"
    C.write(path, state(), {}, card={"v": 1})
    C.write(path, {"w": torch.zeros(3)}, {})
    with pytest.raises(C.CheckpointError, match="does not match its card"):
        C.read(path)
    C.write_card(path, {"v": 2})
    assert json.loads(C.card_path(path).read_text())["v"] == 2 and torch.equal(C.read(path)[0]["w"], torch.zeros(3))


def test_missing_file(tmp_path):
    path = tmp_path / "absent.safetensors"
    for call in (lambda: C.read(path, what="policy"), lambda: C.verify(path, what="policy")):
        with pytest.raises(C.CheckpointError) as err:
            call()
        assert one_line_naming(err, path) == f"{path}: no such policy"
    assert issubclass(C.CheckpointError, ValueError)


def test_the_floor_imports_nothing_of_the_project():
    import ast
    for module in ("checkpoints.py", "files.py"):
        tree = ast.parse((ROOT / "common" / module).read_text())
        names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert not names & {"planner", "sim", "grounding", "policy", "integration"}, (module, names)
