# The paper's optimization (Appendix G) is the default of jepax.train.TrainConfig: AdamW
# lr 7e-5, weight decay 1e-3, batch 256, bf16 where supported, clip 1.0, warmup + cosine,
# 40 epochs; SIGReg beta 0.09, 17 knots, 1024 projections. Nothing to override.
{}
