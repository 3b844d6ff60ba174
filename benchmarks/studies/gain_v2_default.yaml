# The gain study v2 (benchmarks/gain_v2.py --study default): does UniPAD pre-training buy label efficiency?
# Plain YAML read by the runner (not a train.py config group). Everything here is declared before any job runs;
# docs/gain_study.md gives the protocol. Changing a value changes the config hash of the jobs it touches: their
# finished results no longer match and the runner refuses to mix them (start a new study name instead).
name: default
preset: default                       # the job kinds' experiment files: conf/experiment/gain/<preset>/<kind>.yaml
results_dir: docs/results/gain_v2     # per-job result JSON (committed, a few KB each) and summary.json
work_dir: outputs/gain_v2/default     # run folders: checkpoints, logs, exports (never committed)

world:                                # data=synthetic_nuscenes exports (version, frames per scene shared)
  version: v1.0-trainval
  frames_per_scene: 8
  dev:                                # one export: the train pool and the validation scenes
    seed: 4242                        # world seed of the development world
    train_scenes: 40                  # scene indices 0..39: the unlabelled pool and the labelled frames
    val_scenes: 8                     # scene indices 10000..10007: every development choice (budgets)
  test:                               # read only by the report of the finished study (test_scoring below)
    seed: 918273                      # no other config uses this world seed (tests/unit/benchmarks/test_gain_v2_splits.py)
    val_scenes: 24                    # scene indices 10000..10023 of that world (its export: + scene 0, unread)
# on_finish: each fine-tune is scored on the test world as soon as it finishes, while its export exists (a study
# that spans sessions may lose its run folders); the report shows no test number before every fine-tune of a study
# is finished. after_study: --score-test scores them all once the study is finished (needs every export then).
test_scoring: on_finish

fractions: [0.05, 0.1, 0.2, 1.0]      # data.label_fraction of the fine-tunes (nested subsets)
replicates:                           # one pre-training per replicate; its pair of arms shares the other two seeds
  - {pretrain_seed: 101, finetune_seed: 201, subset_seed: 301}
  - {pretrain_seed: 102, finetune_seed: 202, subset_seed: 302}
  - {pretrain_seed: 103, finetune_seed: 203, subset_seed: 303}
pretrain_steps: 600                   # trainer.max_steps of every pre-training; the compute-matched arm adds them
budgets: select                       # fine-tune steps per fraction: "select" = budgets.json of --select-budgets,
                                      # or a map {fraction: steps} declared here
budget_search:                        # --select-budgets: scratch arm, replicate 0, on the validation scenes
  start: 100                          # B = start, 2 start, 4 start, ... until doubling B moves the metric < tolerance
  max: 1600
  tolerance: 0.10
arms: [scratch, unipad, scratch_cm]   # scratch_cm: scratch + pretrain_steps extra fine-tune steps (compute-matched)
camera_init:                          # every image encoder starts from a 2D stage, as the official ones start from
  pretrain: spark2d                   # ImageNet: camera / fusion pre-trainings from the SparK stand-in (self-supervised),
  scratch: semantic2d                 # scratch and scratch_cm camera / fusion fine-tunes from the supervised stand-in
  overrides: []                       # (benchmarks/camera.py's jobs spark2d / semantic2d, one each, on their own pool)
kind_overrides:                       # per job kind, on every job of that kind (pre-trainings and fine-tunes)
  # One volume width for every model: the camera lift (fpn.out_channels = view_transform.out_channels, preset=cpu: 32)
  # at the LiDAR dense stage's (preset=cpu dense3d.out_channels: 64), as the official models share 256. A fusion
  # model sums the two volumes, so only then do a camera and a LiDAR detector merge into one (fusion_merged).
  # Every detection fine-tune scores only what the grid can see: the devkit's class ranges (car 50 m, pedestrian
  # 40 m, ...) clipped to the CPU grid's 32 m (task.evaluator.class_range=grid; docs/gain_study.md "Scoring range"),
  # in validation (budgets) and on the test scenes alike. Declared before any job of the study ran.
  pretrain_camera: &lidar_width [fpn.out_channels=64]
  cam_det: [fpn.out_channels=64, task.evaluator.class_range=grid]
  pretrain_fusion: *lidar_width       # fusion: lidar_dense.out_channels follows the lift's width
  fusion_det: [fpn.out_channels=64, task.evaluator.class_range=grid]
  fusion_merged: [fpn.out_channels=64, task.evaluator.class_range=grid]
  lidar_det: [task.evaluator.class_range=grid]
bootstrap: {n: 10000, seed: 0}        # two-level bootstrap (replicates, then test scenes) of benchmarks/stats.py
alpha: 0.05                           # Holm over the secondary rows

# Per study: the fine-tune kind (v1 experiment file), its pre-training kind, the global LiDAR augmentation of the
# fine-tunes in both arms (conf/augment_lidar/<name>: augment_lidar=<name>, read by data.train_transforms; null =
# the recipe's own), extra overrides, the primary endpoint and the secondary metrics (per scene, test world).
# A fusion_merged study has no pre-training: `merge` names the camera and LiDAR detection studies (declared before
# it) whose fine-tuned detectors, per arm, seed and fraction, are merged into its start; its head overrides are the
# LiDAR study's (the merge keeps the LiDAR detector's projection and head).
studies:
  seg:
    kind: seg
    pretrain: pretrain_lidar
    augment_lidar: official_finetune
    overrides: []
    primary: {metric: miou, fraction: 0.05}
    secondary: []                     # other fractions and the compute-matched control are always secondary
  lidar_det_uvtr:                     # the paper's detector
    kind: lidar_det
    pretrain: pretrain_lidar
    augment_lidar: official_finetune
    overrides: [head=uvtr, "~head.tasks"]
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP, per_class_AP]
  lidar_det_centre:
    kind: lidar_det
    pretrain: pretrain_lidar
    augment_lidar: official_finetune
    overrides: []
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP, per_class_AP]
  cam_det:
    kind: cam_det
    pretrain: pretrain_camera
    augment_lidar: null               # the camera recipe's photometric distortion only (official camera fine-tune)
    overrides: []
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP, per_class_AP]
  fusion_det:
    kind: fusion_det
    pretrain: pretrain_fusion
    augment_lidar: official_finetune
    overrides: []
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP, per_class_AP]
  fusion_merged:                      # the official fusion fine-tune: from the merged fine-tuned detectors
    kind: fusion_merged
    merge: {camera: cam_det, lidar: lidar_det_uvtr}
    augment_lidar: official_finetune
    overrides: [head=uvtr, "~head.tasks"]   # the paper's detector (lidar_det_uvtr), whose head the merge keeps
    primary: {metric: NDS, fraction: 0.05}
    secondary: [mAP, per_class_AP]
