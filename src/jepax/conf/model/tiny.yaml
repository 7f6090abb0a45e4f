# CPU default: 64 px frames, every part scaled down; same code path as the paper preset.
embed_dim: 64
projector_hidden: 256
vision:
  image_size: 64
  patch_size: 8
  hidden_size: 64
  num_layers: 3
  num_heads: 4
predictor:
  depth: 3
  heads: 4
  dim_head: 16
  mlp_dim: 256
physical:
  width: 64
  depth: 3
  heads: 4
  ffn_dim: 128
  embed_hidden: 128
  head_hidden: 128
head:
  hidden: 128
