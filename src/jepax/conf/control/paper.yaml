# @package _global_
# Appendix A: 50 held-out scenarios per family.
scenarios: {per_family: 50}
