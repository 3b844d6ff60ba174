# nuScenes through nuscenes-devkit: data=nuscenes data.root=/path/to/nuscenes [data.version=v1.0-trainval]
# Builds (once) a validated keyframe index under cache_dir; see docs/data.md and
# `python -m unipad.data.nuscenes.prepare --help`.
_target_: unipad.data.nuscenes.datamodule.NuScenesDataModule
root: ???                      # the data root holding <version>/, samples/, sweeps/, lidarseg/
version: v1.0-mini             # v1.0-mini | v1.0-trainval
sweeps: 10                     # LiDAR sweeps per sample incl. the keyframe (1 = keyframe only)
                               # points = x, y, z, intensity, time_lag (s, 0 = keyframe), ring (docs/data.md)
sweep_min_distance: 1.0        # m: sweep points with |x|, |y| below it (the ego's own returns) are dropped
point_range: ${grid.pc_range}  # keep the points inside the volume (train and val, after augmentation); null = all
cameras: [CAM_FRONT, CAM_FRONT_RIGHT, CAM_FRONT_LEFT, CAM_BACK, CAM_BACK_LEFT, CAM_BACK_RIGHT]  # [] = LiDAR only
load_images: true              # false = camera calibrations only (no JPEG is read): LiDAR pre-training
image_size: null               # [H, W] resize (intrinsics follow, also without images), null = native 900 x 1600
splits:                        # default train / val split per version (devkit names)
  v1.0-mini: {train: mini_train, val: mini_val}
  v1.0-trainval: {train: train, val: val}
train_split: null              # null = splits[version].train; or a devkit / splits.json name, or [scene-0001, ...]
val_split: null
label_fraction: 1.0            # fixed, nested, seeded subset of the train keyframes in (0, 1]
subset_seed: 0                 # data seed of that subset (independent of the model seed)
aug_seed: ${seed}              # per-sample augmentation generator: default_rng([aug_seed, epoch, index])
batch_size: 1
num_workers: 2
on_bad_sample: error           # error: one-line error naming the file; skip: drop, log and list the samples
cache_dir: ${paths.cache_dir}/nuscenes
info_cache: null               # explicit info cache file (null = auto path under cache_dir)
progress: true                 # progress bar while building the info cache
cbgs: false                    # class-balanced grouping and sampling of the train frames (official LiDAR fine-tune)
train_transforms:              # unipad.data.transforms, applied per sample after loading (and resizing)
  - ${oc.select:augment.photometric,null}   # PhotoMetricDistortion in the camera / fusion detection recipes, else dropped
  - ${oc.select:augment.object_paste,null}  # GT-paste where set (gt_paste=official), else dropped
  # the global LiDAR augmentation: augment.lidar where set (conf/augment_lidar/; null = none), else the paper's
  # pre-training augmentation (rotation +-0.3925 rad, scale 0.95..1.05, both BEV flips at 0.5)
  - ${oc.select:augment.lidar,${oc.create:{_target_:unipad.data.transforms.GlobalRotScaleFlip,rot_range:[-0.3925,0.3925],scale_range:[0.95,1.05],flip_x_prob:0.5,flip_y_prob:0.5}}}
val_transforms: []
