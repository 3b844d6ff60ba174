# @package data
# preset=cpu, data=nuscenes: loader sizes and image resize (a few minutes on 2 CPU cores).
batch_size: 2
num_workers: 1
image_size: [96, 176]
