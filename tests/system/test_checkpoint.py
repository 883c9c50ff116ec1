"""Checkpoint files that are not uavbs checkpoints: one line that names the file and the cause."""

import pickle
from pathlib import PurePosixPath

import pytest
import torch

from uavbs.system.checkpoint import CheckpointError, load_checkpoint


@pytest.mark.parametrize(
    "write, cause",
    [
        (lambda p: p.write_bytes(b"not a checkpoint"), "UnpicklingError"),
        (lambda p: torch.save({"policy": PurePosixPath("/x")}, p), "Unsupported global"),
        (lambda p: p.write_bytes(pickle.dumps([1, 2])[:5]), "Error"),
    ],
)
def test_an_unreadable_checkpoint_is_one_line_naming_the_file_and_the_cause(tmp_path, write, cause):
    bad = tmp_path / "checkpoint_000001.pt"
    write(bad)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(bad)
    message = str(err.value)
    assert message.startswith(f"{bad}: not a readable uavbs checkpoint (")
    assert cause in message and "\n" not in message and "Please" not in message
