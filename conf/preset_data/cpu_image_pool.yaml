# @package _global_
# preset=cpu, data=image_pool: the CPU camera preset's image size (conf/preset_modality/cpu_camera.yaml), 768 images.
data:
  world:
    image_size: [192, 352]
  train_scenes: 16
  frames_per_scene: 8
  batch_size: 8
