# The gain study v2 on the LiDAR side only, at two label fractions: the part of the default study that fits the
# 2-core development machine in a few sessions (python benchmarks/gain_v2.py --study lidar). The default study's
# protocol (worlds, replicates, pre-training steps, budget rule, arms, scoring range, statistics) with the top-level
# keys below replacing the default's, each whole: label fractions 5 % and 100 % (the primary endpoint's fraction
# and the full set), and the studies lidar_det_uvtr (the paper's detector) and seg. Same config hashes as the
# default study's jobs of the same names only where every protocol key matches; the runner does not share jobs
# across study configs (own results_dir and work_dir).
extends: default
name: lidar
results_dir: docs/results/gain_v2_lidar
work_dir: outputs/gain_v2/lidar

fractions: [0.05, 1.0]

studies:
  seg:
    kind: seg
    pretrain: pretrain_lidar
    augment_lidar: official_finetune
    overrides: []
    primary: {metric: miou, fraction: 0.05}
    secondary: []
  lidar_det_uvtr:                     # the paper's detector
    kind: lidar_det
    pretrain: pretrain_lidar
    augment_lidar: official_finetune
    overrides: [head=uvtr, "~head.tasks"]
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP, per_class_AP]
