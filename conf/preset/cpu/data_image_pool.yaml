# @package data
# preset=cpu, data=image_pool: the CPU camera preset's image size (conf/preset/cpu/camera.yaml), 768 images.
world:
  image_size: [192, 352]
train_scenes: 16
frames_per_scene: 8
batch_size: 8
