# @package data
# preset=test, data=nuscenes: loader sizes and image resize (tiny and fast, for tests).
batch_size: 1
num_workers: 0
cache_dir: null
image_size: [32, 56]
sweeps: 1
progress: false
