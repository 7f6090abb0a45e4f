# The paper's sizes (Appendix G) are the defaults of jepax.models.config.ModelConfig:
# ViT-Tiny/14 at 224 px (192-d, 5.50M parameters), projector hidden 2048, predictor 6 layers x
# 16 heads x 64, FFN 2048, dropout 0.1, H = 3; physical encoder 3 blocks x 4 heads, width 192,
# FFN 256. Nothing to override.
{}
