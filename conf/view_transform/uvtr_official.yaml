# The official vs0.1 camera lift (Uni3DViewTrans + SimpleDepth, detectors/uvtr_ssl.py UVTRSSL): a 1x1 input
# projection of every FPN level, a 1x1 depth conv on it (softmax over 64 bins of 1 m from 0 m: frustum_range
# [.., 0, .., 64], frustum_size [.., 1.0]), voxels sampled in every view and level, summed over both
# (unipad/view_transforms/uvtr_official.py). Meant with fpn=stages234_extra (experiment=paper_abl_*).
_target_: unipad.view_transforms.uvtr_official.UVTROfficialViewTransform
grid: ${grid}
in_channels: ${fpn.out_channels}
out_channels: ${fpn.out_channels}
levels: null                   # every FPN level (4 with fpn=stages234_extra)
depth_bins: [0.0, 64.0, 1.0]   # [min, max, step] metres: 64 bins
num_convs: 0                   # no learnable 3D convs in pre-training (official); fine-tuning sets 3
camera_reduce: sum
sampling_geometry: project     # project: voxel centres, align_corners=False (the project's pixel model, as every
                               # lift); official: Uni3DViewTrans as written (min corners, align_corners=True, bins
                               # over [min, max]; experiment=paper_abl_* sets it, so converted checkpoints match)
