# @package augment
# No global LiDAR augmentation (the official camera pre-training and camera fine-tunes have none).
lidar: null
