# The default FPN at preset=cpu: one stride-8 output fed by stages 2-4 (top-down), lifted by LSS. With the preset's
# 192 x 352 camera images its frustum reaches >= 90 % of the in-view voxels up to 32 m (docs/benchmarks.md,
# "Lift coverage"; the earlier stage-3 neck on 96 x 176 images reached 33 %). view_transform=uvtr fpn=default is
# the 4-level alternative.
defaults:
  - stage2
