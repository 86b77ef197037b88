"""The paper's published numbers (Bastas, Kravaris & Vouros, §5.2, Tables 1 and 2), to print beside ours.

Test set: 50 LEBL→LEMD flights of April 2016, 20 runs each (1000 experiments per setting and M).
Table 2's ATE/CTE/V are signed means in metres; its ETA column is the mean ETA error in seconds
(all positive: read here as the mean absolute error).
"""

from __future__ import annotations

PAPER_TABLE1_RMSE_M: dict[str, dict[float, tuple[float, float, float, float]]] = {
    # setting → M → (Long, Lat, Alt, 3D) RMSE in metres
    "OnePolicy": {
        0.0: (14350, 8347, 457, 17279),
        0.2: (13780, 8311, 550, 16825),
        0.5: (9726, 8847, 427, 14066),
        0.7: (5979, 7059, 246, 9916),
    },
    "MultPolicies": {
        0.0: (10932, 5577, 333, 12652),
        0.2: (10252, 5477, 402, 12048),
        0.5: (7490, 6679, 324, 10565),
        0.7: (4430, 6360, 188, 8033),
    },
}

PAPER_TABLE2_TRACK: dict[str, dict[float, tuple[float, float, float, float]]] = {
    # setting → M → (ATE m, CTE m, V m, ETA s)
    "OnePolicy": {
        0.0: (-31.6, 577.0, 67.0, 245.96),
        0.2: (-99.4, 808.5, 121.3, 288.65),
        0.5: (984.9, 1657.1, 115.6, 398.34),
        0.7: (851.5, 1540.7, 25.8, 460.56),
    },
    "MultPolicies": {
        0.0: (305.8, 154.0, 23.8, 274.10),
        0.2: (454.5, 391.8, 57.6, 268.70),
        0.5: (826.0, 875.1, 79.5, 325.84),
        0.7: (1065.0, 1133.0, 5.1, 369.03),
    },
}

PAPER_CLASSIFIER_ACCURACY = (0.976, 0.0094)
"""Mean and standard deviation over 100 runs of the future-trajectory classifier (§5.2)."""
