# CPU default: a few minutes per arm on 2 cores.
epochs: 5
batch_size: 64
num_workers: 0
optim:
  lr: 1.0e-3
