"""Numerics of quantization (no graph walking): the public API of `sad_deploy.quant`.

- Formats: `IntNumerics` (fixed point, `loihi()` preset) and `FloatNumerics` (identity).
- Weights: ``w ~= w_int * 2^e * scale`` with the best non-clipping exponent (`quantize_weights`);
  biases as mantissa << exponent (`quantize_bias`).
- LIF: SAD's ``H = V + (X - V)/tau`` mapped onto a current-based integer LIF with du = 2^12,
  dv = 2^12/tau and W/tau folded into the weights (`lif_params_to_int`, `int_lif_step`,
  `int_lif_run`); equations and the exactness theorem are in `sad_deploy.quant.lif`.
- Kernels: exact `int_linear` / `int_conv2d`, `align_input` (act_shift), `saturate_bits`,
  `wrap_bits`, `fit_bits` (bounds in `sad_deploy.quant.intops`).
- Graded spikes: `calibrate_graded`, `quantize_graded`.
- Graphs: `numerics_from_profile`, `calibrate_graph`, `quantize_graph` -> `QuantizedGraph`
  (spec table in `sad_deploy.quant.qspec`), `run_quantized` -> `QuantizedRun` (the bit-exact
  integer reference), `quantization_report` -> `QuantReport`; `save_quantized` /
  `load_quantized` (a directory: graph + JSON spec table).
"""

from __future__ import annotations

from sad_deploy.quant.calibrate import (
    IDENTITY_CALIBRATION,
    CalibrationMethod,
    GradedCalibration,
    calibrate_graded,
    quantize_graded,
)
from sad_deploy.quant.diagnostics import LayerReport, QuantReport, quantization_report
from sad_deploy.quant.graph_calib import calibrate_graph, split_groups
from sad_deploy.quant.graph_quant import QuantOptions, quantize_graph
from sad_deploy.quant.intops import (
    FLOAT64_EXACT_BOUND,
    OVERFLOW_TABLE,
    align_input,
    fan_in_bound,
    fit_bits,
    int_conv2d,
    int_linear,
    saturate_bits,
    shift_left,
    wrap_bits,
)
from sad_deploy.quant.lif import (
    IntLIFParams,
    IntLIFRun,
    OverflowCounts,
    choose_lif_scale,
    decay_toward_zero,
    int_lif_run,
    int_lif_step,
    lif_params_to_int,
)
from sad_deploy.quant.numerics import (
    FloatNumerics,
    IntNumerics,
    Numerics,
    OverflowMode,
    ThresholdCompare,
    float32,
    is_integer,
    loihi,
)
from sad_deploy.quant.profile_numerics import numerics_from_profile
from sad_deploy.quant.qspec import (
    CalibrationStats,
    Conversion,
    GlueSpec,
    GroupSpec,
    NeuronSpec,
    NodeSpec,
    QuantizedGraph,
    SynapseSpec,
)
from sad_deploy.quant.reference import QuantizedRun, convert, run_quantized
from sad_deploy.quant.store import load_quantized, save_quantized
from sad_deploy.quant.weights import (
    ErrorStats,
    QuantizedBias,
    QuantizedTensor,
    best_exponents,
    quantize_bias,
    quantize_weights,
)

__all__ = [
    "FLOAT64_EXACT_BOUND",
    "IDENTITY_CALIBRATION",
    "OVERFLOW_TABLE",
    "CalibrationMethod",
    "CalibrationStats",
    "Conversion",
    "ErrorStats",
    "FloatNumerics",
    "GlueSpec",
    "GradedCalibration",
    "GroupSpec",
    "IntLIFParams",
    "IntLIFRun",
    "IntNumerics",
    "LayerReport",
    "NeuronSpec",
    "NodeSpec",
    "Numerics",
    "OverflowCounts",
    "OverflowMode",
    "QuantOptions",
    "QuantReport",
    "QuantizedBias",
    "QuantizedGraph",
    "QuantizedRun",
    "QuantizedTensor",
    "SynapseSpec",
    "ThresholdCompare",
    "align_input",
    "best_exponents",
    "calibrate_graded",
    "calibrate_graph",
    "choose_lif_scale",
    "convert",
    "decay_toward_zero",
    "fan_in_bound",
    "fit_bits",
    "float32",
    "int_conv2d",
    "int_lif_run",
    "int_lif_step",
    "int_linear",
    "is_integer",
    "lif_params_to_int",
    "load_quantized",
    "loihi",
    "numerics_from_profile",
    "quantization_report",
    "quantize_bias",
    "quantize_graded",
    "quantize_graph",
    "quantize_weights",
    "run_quantized",
    "saturate_bits",
    "save_quantized",
    "shift_left",
    "split_groups",
    "wrap_bits",
]
