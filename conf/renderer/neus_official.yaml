# NeuS as the official render head runs it (the paper_* experiments): sdf_field.py get_alpha, renderers.py
# DepthRenderer — the cos section estimator with the SDF, gradient and colour at the sample starts; depth from the
# starts, clipped to the sample range of the frame's rays. The CPU default (renderer=neus) keeps the paper's Eq. 3.
defaults:
  - neus
  - _self_

alpha: cos
cos_at: start
depth_at: start
depth_clip: frame
