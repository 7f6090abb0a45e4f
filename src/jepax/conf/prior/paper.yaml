# @package _global_
# The paper's budget (Appendix G): 20,000 AdamW steps of batch 256, the defaults of
# jepax.plan.config.ActionPriorConfig.
