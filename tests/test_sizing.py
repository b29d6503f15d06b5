"""Head sizes against the paper's counts, and the parameter-matched from-scratch DiT."""

import json

import pytest
import torch

from alter.cli import main
from alter.models.config import get_scale
from alter.models.dit import DiT
from alter.models.residual import CoordinationHead
from alter.models.sizing import (
    FS_TOLERANCE,
    HEAD_TOLERANCE,
    PAPER_HEAD_PARAMETERS,
    SIZES,
    base_parameters,
    head_config,
    head_parameters,
    match_from_scratch,
)
from alter.pretrain import with_state_groups


@pytest.fixture(autouse=True)
def one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


PAPER = get_scale("paper").model  # one 128 px camera + 13-D proprio: 17,446,215 parameters
PAPER_BASE = 17_446_215


@pytest.mark.parametrize("size", SIZES)
def test_head_sizes_match_the_paper_within_half_a_percent(size):
    trainable = head_parameters(PAPER, head_config(PAPER, size))
    total = base_parameters(PAPER) + trainable
    assert base_parameters(PAPER) == PAPER_BASE
    published = PAPER_HEAD_PARAMETERS[size]
    assert abs(trainable / published["trainable"] - 1) <= HEAD_TOLERANCE
    assert abs(total / published["total"] - 1) <= HEAD_TOLERANCE


def test_the_main_head_is_the_authors_shape_with_a_180k_side_cnn():
    head = head_config(PAPER, "L")
    assert (head.d_model, head.heads, head.ff_dim) == (128, 4, 512)
    module = CoordinationHead(PAPER, head)
    cnn = sum(p.numel() for p in module.side.cnn.parameters())
    assert (
        170_000 <= cnn <= 190_000
        and len([m for m in module.side.cnn.modules() if isinstance(m, torch.nn.Conv2d)]) == 4
    )


@pytest.mark.parametrize("size", SIZES)
def test_fs_is_matched_to_base_plus_head_within_0_0013_percent_by_widths_only(size):
    target = base_parameters(PAPER) + head_parameters(PAPER, head_config(PAPER, size))
    match = match_from_scratch(PAPER, target)
    assert match.rel_error <= FS_TOLERANCE
    changed = {k for k, v in match.model.to_dict().items() if v != PAPER.to_dict()[k]}
    assert changed <= {"d_model", "ff_dim"}
    assert match.model.d_model >= PAPER.d_model and match.model.ff_dim >= PAPER.ff_dim
    assert match.model.d_model % match.model.heads == 0


def test_meta_device_counts_are_the_real_modules_counts():
    halves = (tuple(range(39)), tuple(range(39, 78)))  # the objects tokeniser's groups of a 78-D state
    default = get_scale("default").model.replace(state_dim=78, proprio_dim=8, state_groups=halves)
    for model in (default, get_scale("smoke").model.replace(state_dim=78, proprio_dim=8)):
        for size in ("XS", "L"):
            head = head_config(model, size)
            real = sum(p.numel() for p in CoordinationHead(model, head).parameters())
            assert real == head_parameters(model, head)
        fs = match_from_scratch(
            model, base_parameters(model) + head_parameters(model, head_config(model, "L"))
        )
        assert sum(p.numel() for p in DiT(fs.model).parameters()) == fs.params


def test_smaller_scales_keep_the_papers_trainable_fractions():
    default = with_state_groups(get_scale("default").model.replace(state_dim=103, proprio_dim=8))
    heads = [head_config(default, size) for size in SIZES]
    assert [(h.d_model, h.depth) for h in heads] == [(16, 3), (32, 4), (48, 4), (64, 5)]
    base = base_parameters(default)
    counts = [head_parameters(default, h) for h in heads]
    assert counts == sorted(counts) and counts[-1] < base
    for size, count in zip(SIZES, counts, strict=True):
        paper = PAPER_HEAD_PARAMETERS[size]["trainable"] / PAPER_HEAD_PARAMETERS[size]["total"]
        assert abs(count / (base + count) - paper) < 0.01, size  # within a percentage point
    # the depth is the best one for the fraction: one block more or less is further from the paper's
    for size, head in zip(SIZES, heads, strict=True):
        paper = PAPER_HEAD_PARAMETERS[size]["trainable"] / PAPER_HEAD_PARAMETERS[size]["total"]
        error = [
            abs(n / (base + n) - paper)
            for n in (
                head_parameters(default, head.replace(depth=k))
                for k in (head.depth - 1, head.depth, head.depth + 1)
                if k >= 1
            )
        ]
        assert min(error) == error[-2], size


def test_params_command_reports_heads_and_matched_fs(capsys):
    assert main(["params", "--scale", "paper"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["base_total"] == PAPER_BASE
    assert set(report["heads"]) == set(report["fs_matched"]) == set(SIZES)
    for size in SIZES:
        head, fs = report["heads"][size], report["fs_matched"][size]
        assert head["total"] == PAPER_BASE + head["trainable"] == fs["target"]
        assert (
            fs["rel_error"] <= FS_TOLERANCE
            and abs(fs["params"] - fs["target"]) / fs["target"] == fs["rel_error"]
        )
