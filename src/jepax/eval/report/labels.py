"""How the report names and orders arms (the paper's labels and order); environments are
named and ordered by their suites (`Suite.label`, `Suite.report_order`)."""

ARM_ORDER = (
    "jepax",
    "visual",
    "regress",
    "distill",
    "shuffle",
    "cross_only",
    "share_only",
    "align_only",
    "fut_abs",
    "fut_delta",
)
ARM_LABEL = {
    "jepax": "JEPA-x",
    "visual": "Visual",
    "regress": "Regress",
    "distill": "Distill",
    "shuffle": "Shuffle",
    "cross_only": "Cross-only",
    "share_only": "Share-only",
    "align_only": "Align-only",
    "fut_abs": "Fut-abs",
    "fut_delta": "Fut-delta",
}
"""Arms in the order of the paper's tables; ``ARM_LABEL``: their names there."""
