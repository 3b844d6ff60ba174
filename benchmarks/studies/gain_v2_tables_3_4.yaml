# The paper's Tables 3 and 4 at CPU sizes (benchmarks/gain_v2.py --study tables_3_4; docs/gain_study.md, "Tables 3-4"):
# UniPAD against the competing pre-training objectives (occupancy, MAE, contrast for LiDAR; depth for cameras) and
# against Table 3's detector inits of the camera encoder (the monocular 3D detector), every arm on the same encoder,
# data, fine-tune budget, seeds, label subsets and augmentation.
# `extends: default`: the default study's world (development and test worlds: the same test scenes), replicates,
# pre-training steps, budget rule, arms, camera_init, kind_overrides and statistics, each top-level key below
# replacing the default's whole. Editing gain_v2_default.yaml changes this study too (its finished results then
# carry another config hash and the runner refuses to mix them).
# Label fractions: the paper's ablation setting, which its Tables 3-4 use (the LiDAR baseline 46.7 NDS and the
# camera one 25.2 are its ablation baselines, not its full-data ones): LiDAR fine-tunes on 20 % of the labelled
# frames, camera fine-tunes on 50 % ("fine-tuning is conducted for 12 epochs on 50 % of the image data and for 20
# epochs on 20 % of the point data"); each study at its one fraction, the primary endpoint there.
#
# Plan (python benchmarks/gain_v2.py --study tables_3_4 --list): 54 jobs = 3 2D stages (spark2d, semantic2d,
# mono3d2d) + 18 pre-trainings (per replicate: LiDAR render / occupancy / mae / contrast, camera render / depth)
# + 33 fine-tunes (3 replicates x (6 LiDAR arms at 20 % + 5 camera arms at 50 %)); before them --select-budgets'
# 4-10 scratch budget runs (2 studies x 1 fraction x 2-5 budgets), after them 33 test scorings.
# Wall time, ESTIMATED (nothing of it has run), one job at a time at one thread, from the per-step and per-job
# times in docs/benchmarks.md and docs/pretexts.md: ~5.4 h of 2D stages and pre-trainings, 9-30 h of fine-tunes
# (selected budgets of 400-1600 steps), 0.3-3 h of budget runs, ~0.3 h of test scoring: ~15-40 h on the 2-core
# machine (docs/gain_study.md, "Tables 3-4", has the arithmetic). Run it on a GPU machine or by --only.
extends: default
name: tables_3_4
results_dir: docs/results/gain_v2_tables_3_4
work_dir: outputs/gain_v2/tables_3_4

fractions: [0.2, 0.5]                 # the union of the studies' own fractions (nested subsets, as in the default)

studies:
  lidar_det_uvtr:                     # Table 4: UVTR-L; the default study's lidar_det_uvtr plus the pretext arms
    kind: lidar_det
    pretrain: pretrain_lidar
    augment_lidar: official_finetune
    overrides: [head=uvtr, "~head.tasks"]
    fractions: [0.2]                  # the paper's LiDAR ablation fine-tunes: 20 % of the point data
    primary: {metric: NDS, fraction: 0.2}
    secondary: [mAP, per_class_AP]
    pretext_arms: [occupancy, mae, contrast]   # contrast's frozen 2D network: camera_init's init2d/semantic2d
    paper:
      table: "Table 4 (UVTR-L, nuScenes val, NDS / mAP in %, the paper's LiDAR ablation setting)"
      rows:
        scratch: {row: "baseline", NDS: 46.7, mAP: 39.0}
        occupancy: {row: "+ occupancy (ALSO)", NDS: 48.2, mAP: 41.2}
        mae: {row: "+ MAE (GD-MAE)", NDS: 48.8, mAP: 42.6}
        contrast: {row: "+ contrast (PPKT)", NDS: 49.2, mAP: 48.8}
        unipad: {row: "+ UniPAD", NDS: 55.8, mAP: 48.1}
  cam_det:                            # Table 3: the default study's cam_det (centre head: see the docs) plus two arms
    kind: cam_det
    pretrain: pretrain_camera
    augment_lidar: null
    overrides: []
    fractions: [0.5]                  # the paper's camera ablation fine-tunes: 50 % of the image data
    primary: {metric: NDS, fraction: 0.5}
    secondary: [mAP, per_class_AP]
    pretext_arms: [depth]             # DD3D-style dense depth pre-training, no labels
    init_arms: {mono3d: mono3d2d}     # the image encoder from the FCOS3D-style stage (3D box labels, world seed 1001)
    paper:
      table: "Table 3 (UVTR-C, nuScenes val, NDS / mAP in %, the paper's camera ablation setting)"
      rows:
        scratch: {row: "baseline (ImageNet-supervised init)", NDS: 25.2, mAP: 23.0}
        depth: {row: "+ depth estimator (DD3D)", NDS: 26.9, mAP: 25.1}
        mono3d: {row: "+ monocular 3D detector (FCOS3D)", NDS: 31.7, mAP: 29.0}
        unipad: {row: "+ UniPAD", NDS: 32.9, mAP: 32.6}
      without_arm:
        - row: "+ 2D detector (Mask R-CNN, nuImages 2D labels)"
          NDS: 29.4
          mAP: 27.7
          note: "its stand-in, the supervised 2D stage init2d/semantic2d, is already the scratch arm's init: the two rows coincide here"
