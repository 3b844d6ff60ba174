# @package augment
# GT-paste (object database sampling) as the official final LiDAR fine-tune (final_uvtr_lidar_vs0.075_finetune.py:
# UnifiedObjectSample with DataBaseSampler rate 1.0, filter_by_min_points 5, these sample_groups). The database is
# built once from the training split into cache_dir (unipad/augment/gt_database.py). LiDAR only: images are not
# pasted (the official fusion fine-tune pastes image crops too). Read by data=nuscenes / synthetic_nuscenes;
# e.g. gt_paste=official.
object_paste:
  _target_: unipad.augment.gt_database.ObjectPaste
  sample_groups: {car: 2, truck: 3, construction_vehicle: 7, bus: 4, trailer: 6, barrier: 2, motorcycle: 6,
                  bicycle: 6, pedestrian: 2, traffic_cone: 2}
  min_points: 5
  database: null                          # null = <cache_dir>/gt_database-<hash of settings and data>.npz
  cache_dir: ${paths.cache_dir}/gt_database
