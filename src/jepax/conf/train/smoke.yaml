# Seconds on a CPU, for tests.
epochs: 2
batch_size: 8
num_workers: 0
progress: false
optim:
  # The paper's 7e-5 is tuned for 40 epochs over 1.44M transitions; these few-epoch CPU
  # runs need a larger step to learn anything.
  lr: 1.0e-3
loss:
  sigreg_num_proj: 64
