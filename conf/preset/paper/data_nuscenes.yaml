# @package data
# preset=paper, data=nuscenes: loader sizes and image resize (the paper's sizes (GPU)).
batch_size: 4
num_workers: 8
image_size: null
