# @package _global_
# PPKT-style pixel-to-point contrast (Liu et al., 2021): the volume's feature at each LiDAR point that projects into
# a camera against a frozen pre-trained 2D network's feature at its pixel, InfoNCE over the batch's pairs
# (unipad/pretext/contrast.py). modality=lidar. The 2D network is an in-project 2D stage's ConvNeXt: give its export,
# e.g. task.pretext.image_net.weights=outputs/runs/SEMANTIC2D/pretrained.pt (python train.py experiment=pretrain2d_semantic
# encoder=convnext_nano); its depths / dims must be the stage's (here convnext_nano's). Unmasked input, as PPKT;
# no renderer, no rays, no render panels.
task:
  renderer: null
  rays: null
  pretext:
    _target_: unipad.pretext.contrast.PixelPointContrast
    in_channels: ${neck.out_channels}
    image_net:
      _target_: unipad.encoders.camera_convnext.ConvNeXt
      depths: [1, 1, 2, 1]      # convnext_nano (conf/encoder/convnext_nano.yaml): the 2D stages' CPU backbone
      dims: [16, 32, 64, 128]
      out_indices: [0, 1, 2, 3]
      init: stage               # the camera_encoder part of a 2D stage's pretrained.pt (file: an ImageNet ConvNeXt)
      weights: null             # required
    image_level: 1              # stride 8
    dim: 64
    temperature: 0.07           # PPKT
    pairs_per_frame: ${budget.rays_per_frame}   # the render arm's ray budget
    loss_weights:
      contrast: 1.0
data:
  load_images: true             # the 2D network reads the images (LiDAR pre-training loads calibrations only)
mask: null
callbacks:
  render_maps: null
optimized_metric: val/loss_contrast
