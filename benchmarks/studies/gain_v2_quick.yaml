# The gain study v2 smoke (benchmarks/gain_v2.py --study quick): the default study's protocol at the v1 quick
# preset's tiny sizes, 2 steps per job, numbers meaningless. Two replicates only (smoke: true lifts the >= 3 rule)
# and its own test world, so a smoke never touches the default study's test scenes.
name: quick
smoke: true
preset: quick
results_dir: outputs/gain_v2/quick/results
work_dir: outputs/gain_v2/quick/work

world:
  version: v1.0-trainval
  frames_per_scene: 2
  dev: {seed: 4242, train_scenes: 2, val_scenes: 2}
  test: {seed: 918274, val_scenes: 2}

fractions: [0.05]
replicates:
  - {pretrain_seed: 101, finetune_seed: 201, subset_seed: 301}
  - {pretrain_seed: 102, finetune_seed: 202, subset_seed: 302}
pretrain_steps: 2
budgets: {0.05: 2}
budget_search: {start: 1, max: 4, tolerance: 0.10}
arms: [scratch, unipad, scratch_cm]
kind_overrides:                       # the camera lift at the LiDAR dense stage's width (preset=test: 16, not 8)
  pretrain_camera: &lidar_width [fpn.out_channels=16]
  cam_det: *lidar_width
  pretrain_fusion: *lidar_width
  fusion_det: *lidar_width
  fusion_merged: *lidar_width
bootstrap: {n: 1000, seed: 0}
alpha: 0.05

studies:
  lidar_det_centre:
    kind: lidar_det
    pretrain: pretrain_lidar
    augment_lidar: official_finetune
    overrides: []
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP]
  seg:
    kind: seg
    pretrain: pretrain_lidar
    augment_lidar: official_finetune
    overrides: []
    primary: {metric: miou, fraction: 0.05}
    secondary: []
  cam_det:
    kind: cam_det
    pretrain: pretrain_camera
    augment_lidar: null
    overrides: []
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP]
  fusion_merged:                      # --only fusion_merged: its camera and LiDAR detectors, merges and fusions
    kind: fusion_merged
    merge: {camera: cam_det, lidar: lidar_det_centre}
    augment_lidar: official_finetune
    overrides: []
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP]
