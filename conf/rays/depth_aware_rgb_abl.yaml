# The vs0.1 ablation pipeline's rays (uvtr_cam_vs0.1_pretrain.py ray_sampler_cfg): depth-aware rays through the
# LiDAR points between 3 m and far_radius=50 m (xy) from the LiDAR, topped up with colour-only pixel rays
# (vs0.075: the default far_radius 100, rays=depth_aware_rgb). experiment=paper_abl_pretrain_camera's option.
defaults:
  - depth_aware_rgb

far_radius: 50.0
