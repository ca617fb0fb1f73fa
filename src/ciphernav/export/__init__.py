"""torch model -> Program (SEAM A): BatchNorm folding, activations as polynomials, calibration."""
