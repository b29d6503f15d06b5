"""alter.checkpoints writes byte-identical files for the same weights and config."""

import hashlib

import pytest
import torch
from torch import nn

from alter.checkpoints import load_weights, save_weights
from alter.errors import AlterError


def test_the_same_checkpoint_saved_again_is_byte_identical(tmp_path):
    """safetensors writes its metadata map in a random order per call; save_weights sorts it, so
    twelve saves (two orders are each likely ~1/2 without the sort) give one file."""
    torch.manual_seed(0)
    module = nn.Linear(3, 2)
    config = {"kind": "base", "note": "x/y ü", "sizes": [1, 2]}
    digests = set()
    for i in range(12):
        path = tmp_path / f"ck{i}.safetensors"
        save_weights(module, path, config)
        digests.add(hashlib.sha256(path.read_bytes()).hexdigest())
    assert len(digests) == 1
    tensors, read = load_weights(tmp_path / "ck0.safetensors")
    assert read == config and torch.equal(tensors["weight"], module.weight.detach())


def test_a_damaged_checkpoint_is_still_refused_after_the_header_rewrite(tmp_path):
    path = tmp_path / "ck.safetensors"
    save_weights(nn.Linear(3, 2), path, {"kind": "base"})
    raw = bytearray(path.read_bytes())
    raw[-1] ^= 0xFF  # a flipped bit in the last tensor
    path.write_bytes(bytes(raw))
    with pytest.raises(AlterError, match="do not match"):
        load_weights(path)
