# One run = this file + one option per component group + the files of one preset folder + one experiment
# (docs/configs.md). `python train.py --help` lists the options, `python train.py --cfg job` prints the composed
# config, `python train.py --info defaults` the files. Group values override the keys below.
defaults:
  - _self_
  - paths: default
  - data: synthetic
  - encoder: voxelnet
  - mask: point_blocks
  - neck: projection
  - renderer: neus
  - head: center          # the detection head (task=detection): center | uvtr
  - rays: camera_or_lidar
  - task: pretrain
  - scheduler: one_cycle
  - trainer: default
  - callbacks: default
  - logger: tensorboard
  - modality: lidar
  # The sizes: the files of one folder conf/preset/<preset>/ (test | cpu | paper; sizes only, never a component).
  - optional preset: cpu                      # the folder's name (no conf/preset/<preset>.yaml: `optional` skips it)
  - preset@data: ${preset}/data_${data}       # data sizes of the data source
  - preset@_global_: ${preset}/${modality}    # encoder sizes of the modality (+ the folder's common.yaml; camera image sizes)
  - optional preset@head: ${preset}/head_${head}   # detection-head sizes (absent: the head group's own)
  - pretext: render      # the pre-training objective (task=pretrain): render | occupancy | mae | depth
  - debug: null
  - augment_lidar: null    # global LiDAR augmentation on nuScenes-format data: official_pretrain | official_finetune | none
  - gt_paste: null         # GT-paste (object database sampling): official
  - pretext2d: null       # the 2D stage's pretext (task=pretrain2d: spark | semantic | mono3d)
  - decoder_depth: null   # (D_SDF, D_RGB) pairs of the ablation, e.g. decoder_depth=sdf4_rgb3
  # The recipe: one file conf/experiment/<name>.yaml holding every value of it (lrs, schedule, loss weights,
  # parts); by default the one of the task and modality, else a named run, e.g. experiment=paper_pretrain_lidar.
  - experiment: ${task}_${modality}
  - override hydra/job_logging: unipad
  - override hydra/callbacks: multirun_summary   # the jobs compared (exit 1 if one failed) at the end of a multirun

seed: 0
# Stage hand-off for fine-tuning tasks: a pretrained.pt from a pre-training run (null = from scratch).
pretrained: null
pretrained_parts: null     # which exported parts to load, e.g. [lidar_encoder]; null = every part but projection and head; all = every part
pretrained_strict: true    # a missing key fails the run; false = report it and go on
allow_frozen_random_init: false  # true: run encoder.frozen_stages >= 0 on random weights (refused by default)
finetune: null             # overrides of a fine-tune stage run after this one, e.g. [task=segmentation] (unipad/app/stages.py)
command_line: null         # set by train.py: this run's overrides (eval.py / predict.py recompose config groups from it)
# The unified volume every stage shares (paper: 180 x 180 x 5 over [-54,-54,-5, 54,54,3]).
grid:
  _target_: unipad.geometry.VolumeGrid
  pc_range: [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0]
  voxel_size: [0.6, 0.6, 1.6]
# Ray budget, read by every ray selection option (`rays` group).
budget:
  rays_per_view: 512      # camera-ray options
  rays_per_frame: 3072    # rays=lidar_origin (= 6 views x 512)
  max_memory_gb: null     # refuse a run whose render head would need more (GiB per process); null = half the available
validate_before_fit: true  # one validation pass before training: the "start" numbers in summary.json
ckpt_path: null            # a checkpoint to resume from (a path, or "last" = this run folder's checkpoints/last.ckpt)
# resume=auto: continue from <paths.run_dir>/checkpoints/last.ckpt when it exists (else start fresh).
# Give the run a fixed folder so the same command resumes it: hydra.run.dir=outputs/runs/NAME resume=auto
resume: false
checkpoint_every_n_steps: 500   # latest checkpoint (last.ckpt) every K optimizer steps as well as each epoch; 0 = epochs only
guard:                     # non-finite guard (callbacks.nonfinite_guard): skip NaN/Inf steps, abort after a run of them
  max_consecutive: 5
  check_gradients: true
optimized_metric: val/loss_depth
threads: null              # torch intra-op threads (null = torch default)

hydra:
  run:
    dir: ${paths.output_dir}/runs/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${paths.output_dir}/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  help:  # the preset folders are not a group of files: --help names them here (tests/integration/test_pretrain.py)
    header: |
      ${hydra.help.app_name} is powered by Hydra.

      Sizes: preset=test | cpu | paper (default cpu): the files of conf/preset/<preset>/, sizes only (the
      preset/<preset> groups below are those files; preset=, data=, modality= and head= choose them for you).
