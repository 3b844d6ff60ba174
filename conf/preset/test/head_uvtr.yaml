# @package head
# preset=test: a tiny query head (2 layers of 16 wide, 30 queries).
embed_dims: 16
num_queries: 30
num_layers: 2
num_heads: 2
ffn_channels: 32
attn_dropout: 0.0
