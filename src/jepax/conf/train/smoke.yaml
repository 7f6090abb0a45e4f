# Seconds on a CPU, for tests.
epochs: 2
batch_size: 8
num_workers: 0
progress: false
optim:
  lr: 1.0e-3
loss:
  sigreg_num_proj: 64
