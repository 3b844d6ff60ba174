"""Competing pre-training objectives on the same encoders (the ``pretext`` config group; docs/pretexts.md).

The rendering objective stays in :class:`unipad.tasks.pretrain.PretrainTask` (``pretext=render``, the default);
the modules here replace it: :mod:`.occupancy` (ALSO), :mod:`.mae` (GD-MAE / Voxel-MAE), :mod:`.depth` (DD3D).
The interface they share is in :mod:`.base`.
"""
