# Seconds on a CPU, for tests: 32 px frames, 1-2 layers of width 32.
embed_dim: 32
projector_hidden: 64
vision:
  image_size: 32
  patch_size: 8
  hidden_size: 32
  num_layers: 1
  num_heads: 2
predictor:
  depth: 1
  heads: 2
  dim_head: 16
  mlp_dim: 64
physical:
  width: 32
  depth: 1
  heads: 2
  ffn_dim: 64
  embed_hidden: 64
  head_hidden: 64
head:
  hidden: 64
