# CPU default: 2736 optimizer steps of batch 32 (~17 min per arm alone on 2 cores), the
# smallest budget measured at which both Visual and JEPA-x meet the convergence rule on
# Two-Room tiny (docs/results.md, "Two-Room: choosing the training budget" and the demo runs;
# the 3 epochs of batch 64 this preset had before are far from converged). A budget in steps
# gives every corpus the same compute; `train.epochs=N` on the command line returns to an
# epoch budget (jepax.train.compose_config), `train.steps=N` sets another.
steps: 2736
batch_size: 32
num_workers: 0
val_points: 12
optim:
  # The paper's 7e-5 is tuned for 40 epochs over 1.44M transitions; these CPU-sized runs
  # need a larger step to learn anything.
  lr: 1.0e-3
