# @package head
# preset=cpu: the query head at CPU width (the official 6 layers and denoising; 64 wide, 300 queries for a
# 64 x 64 x 4 volume with at most ~60 boxes per frame). No dropout on the attention weights: on a CPU that
# Bernoulli draw per query pair is the head's costliest op (0.41 s of its 1.2 s forward + backward; 0.1 official).
embed_dims: 64
num_queries: 300
ffn_channels: 128
attn_dropout: 0.0
