"""The paper's figures (secure-uav-fhe-kd.tex), the only numbers in the report not read from a
run folder. Each constant names the table or figure it is copied from; none is measured here."""

from __future__ import annotations

from typing import Any

PAPER = "secure-uav-fhe-kd.tex"
MODELS = ("teacher", "student1", "student2")
BLOCKS = ("convolution", "linear", "action_head")
BLOCK_TITLES = {"convolution": "Convolution", "linear": "Linear",
                "action_head": "Action head (paper: OpenAI Gym Library Blackbox)"}

#: Table 2 ("tab:mae"): layer-wise average MAE between plaintext and FHE intermediate outputs.
TABLE2_MAE: dict[str, dict[str, float]] = {
    "convolution": {"teacher": 0.0779, "student1": 0.0860, "student2": 0.0873},
    "linear": {"teacher": 0.0129, "student1": 0.0185, "student2": 0.0203},
    "action_head": {"teacher": 0.0210, "student1": 0.0206, "student2": 0.0201},
}

#: Table 3 ("tab:layer_time"): inference time per block and total, in the unit the paper's
#: table header states (seconds).
TABLE3_SECONDS: dict[str, dict[str, float]] = {
    "convolution": {"teacher": 1_006_337.18, "student1": 9_508.44, "student2": 9_510.22},
    "linear": {"teacher": 13_662.48, "student1": 43_670.76, "student2": 41_989.52},
    "action_head": {"teacher": 4_574.82, "student1": 4_725.92, "student2": 4_668.19},
    "total": {"teacher": 1_024_754.48, "student1": 57_905.12, "student2": 56_167.93},
}

#: Abstract and Results: the speed-up from knowledge distillation (Teacher vs Student2), "18x".
SPEEDUP_DISTILLATION = 18.0

#: Abstract and Results: R2 of the encrypted against the plaintext outputs.
R2_ENCRYPTED_VS_PLAIN: dict[str, float] = {"teacher": 0.9631, "student2": 0.9499}

#: Figure "kd_proof" (filter sweep of the Student network), read off its pgfplots tables.
SWEEP: dict[str, Any] = {
    "filters": [16, 32, 64, 128],
    "mae": [0.1724, 0.0873, 0.0814, 0.0791],
    "r2": [0.9073, 0.9499, 0.9566, 0.9578],
    "encrypted_seconds": [4205.10, 9510.22, 14968.49, 35027.18],
}

#: Figure "rel_err": the tanh approximation is evaluated on this many points of [-2, 2]; its
#: coefficients are `ciphernav.fhe.polys.TANH_PAPER`.
TANH_POINTS = 2000
