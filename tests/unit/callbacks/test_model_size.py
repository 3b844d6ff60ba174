import torch.nn as nn
from unipad.callbacks.model_size import model_size_line


def test_model_size_line_counts_parts_largest_first_and_marks_frozen_ones():
    model = nn.Module()
    model.encoder = nn.Linear(100, 100)  # 10100 parameters
    model.head = nn.Linear(10, 2)  # 22
    model.empty = nn.ReLU()
    for p in model.head.parameters():
        p.requires_grad_(False)
    line = model_size_line(model)
    mb = 10122 * 4 / 2**20
    assert line == f"model: 0.01 M parameters (0.01 M trainable), {mb:.1f} MB; encoder 0.01 M, head 22 (frozen)"


def test_lightning_advertising_tips_are_not_logged(caplog):
    import logging

    import lightning as L

    import unipad  # noqa: F401  (installs the filter)

    with caplog.at_level(logging.INFO, logger="lightning.pytorch.utilities.rank_zero"):
        L.Trainer(logger=False, enable_checkpointing=False, max_steps=1, enable_model_summary=False)
    assert caplog.records and not [r for r in caplog.records if "Tip:" in r.getMessage()]
