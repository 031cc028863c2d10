"""The paper's numbers and readings that the analysis holds its results against (docs/method.md, "The claims")."""

from __future__ import annotations

import numpy as np

PROJECTIONS = ("l1", "l2")

PAPER_TABLE = {
    ("l1", "nominal", "nominal"): (2.21, 0.74),
    ("l1", "robust-l1", "nominal"): (2.21, 0.54),
    ("l1", "nominal", "mas-l1"): (0.74, 1.33),
    ("l1", "robust-l1", "mas-l1"): (2.39, 0.47),
    ("l2", "nominal", "nominal"): (2.21, 0.74),
    ("l2", "robust-l2", "nominal"): (1.74, 0.63),
    ("l2", "nominal", "mas-l2"): (0.60, 1.10),
    ("l2", "robust-l2", "mas-l2"): (2.00, 0.61),
}
"""Table I of the paper: (projection, agent, environment) -> (mean, std) of the scaled reward"""

PAPER_CONVERGENCE = {"robust-l1": 4500, "robust-l2": 9000}
"""convergence episodes read from the paper's text (Section V.B)"""

ZONES = (
    (-np.inf, 1.0, "below 1.0: crashed or flew away", "#d62728"),
    (1.0, 2.5, "1.0 to 2.5: landed, engine kept on", "#ff7f0e"),
    (2.5, 3.0, "2.5 to 3.0: landed and shut down", "#2ca02c"),
)
"""the paper's reading of scaled rewards (Section V.C)"""

CONTROL_ORDER = ("nominal", "mas-l1", "random-full-l1", "random-l1", "mas-l2", "random-full-l2", "random-l2")
"""environments in the order tables and figures show them: unattacked, then each attack beside its controls"""
