# CPU default: a few minutes per arm on 2 cores.
epochs: 3
batch_size: 64
num_workers: 0
val_points: 12
optim:
  # The paper's 7e-5 is tuned for 40 epochs over 1.44M transitions; these few-epoch CPU
  # runs need a larger step to learn anything.
  lr: 1.0e-3
