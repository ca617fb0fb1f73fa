"""Options shared by several commands, and their conversion into validated settings.

A bad value is a `typer.BadParameter` (exit code 2, the option named) before any work starts.
"""

from __future__ import annotations

import typer

from ciphernav.config import CKKSConfig, ExportConfig

RELU_MAE = typer.Option(ExportConfig.relu_target_mae, "--relu-mae", min=1e-6,
                        help="largest mean ReLU error of a comparator on calibration data: "
                        "larger is shallower (fewer levels, smaller keys) and less exact")
TANH_MARGIN = typer.Option(ExportConfig.tanh_margin, "--tanh-margin", min=1.0, help="widen "
                           "each calibrated tanh range by this factor before fitting: wider is "
                           "deeper and keeps more held-out inputs inside (check-intervals)")
MAX_RING = typer.Option(CKKSConfig.max_ring_dim, "--max-ring", help="largest ring dimension "
                        "the compiler may choose (a power of two); deeper Programs bootstrap")
CATCH_UP = typer.Option(None, "--catch-up/--no-catch-up", help="a plan that arrives late "
                        "steers back onto its own path over as many steps as it was late "
                        "(sim.latency), or flies its commands as they are (default: the "
                        "world's: on in the built-in world, off in PyFlyt and AirSim)")
MAX_LAYER_KEYS = typer.Option(0, "--max-layer-keys", min=0, help="at most this many baby and "
                              "giant rotation keys per layer where a split allows (fewer keys, "
                              "more key switches); 0: no limit")


def ckks_config(max_ring: int, max_layer_keys: int = 0) -> CKKSConfig:
    """The default 128-bit parameter choice up to ring `max_ring`."""
    if max_ring < 1024 or max_ring & (max_ring - 1):
        raise typer.BadParameter(f"--max-ring must be a power of two >= 1024, got {max_ring}")
    return CKKSConfig(max_ring_dim=max_ring, max_layer_keys=max_layer_keys)


def export_config(relu_mae: float, tanh_margin: float) -> ExportConfig:
    """The export settings of --relu-mae and --tanh-margin (the rest at their defaults)."""
    try:
        return ExportConfig(relu_target_mae=relu_mae, tanh_margin=tanh_margin)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
