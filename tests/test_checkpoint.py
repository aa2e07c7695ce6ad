import pytest
import torch

from robkinet.checkpoint import load_checkpoint, save_checkpoint
from robkinet.errors import CheckpointError


def test_round_trip(tmp_path):
    state = {"w": torch.arange(5.0), "epoch": 3, "history": [{"drp": 0.5}]}
    save_checkpoint(tmp_path / "c.ckpt", state)
    back = load_checkpoint(tmp_path / "c.ckpt")
    assert torch.equal(back["w"], state["w"]) and back["epoch"] == 3
    assert not list(tmp_path.glob("*.tmp"))  # no temporary file left behind


def test_missing(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "nope.ckpt")


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage"])
def test_corruption_is_detected(tmp_path, damage):
    path = tmp_path / "c.ckpt"
    save_checkpoint(path, {"w": torch.randn(100)})
    raw = bytearray(path.read_bytes())
    if damage == "truncate":
        raw = raw[: len(raw) // 2]
    elif damage == "flip":
        raw[-10] ^= 0xFF
    else:
        raw = bytearray(b"not a checkpoint at all")
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="corrupt|not a robkinet checkpoint"):
        load_checkpoint(path)
    assert path.read_bytes() == bytes(raw)  # nothing overwritten
