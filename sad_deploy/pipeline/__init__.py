"""The one orchestration used by the CLI, the tests and the benchmarks.

* `compile_model(CompileOptions, observer) -> CompileResult` runs every stage (trace, passes,
  lower, calibrate, partition, quantize, execute, estimate) and builds the `CompileReport`;
* `compile_to(options, out)` also writes the artifact directory atomically (`write_artifact`);
* `open_artifact`, `rerender`, `run_artifact`, `graph_of` work on compiled artifacts;
* `resolve_model`, `load_model`, `scene_for`: where a model and its scene come from.
"""

from sad_deploy.pipeline.artifact import Artifact, is_artifact, open_artifact
from sad_deploy.pipeline.build import DEFAULT_OUT, compile_to, rerender, write_artifact
from sad_deploy.pipeline.compile import (
    DEFAULT_PROFILE,
    CompileOptions,
    CompileResult,
    Observer,
    compile_model,
)
from sad_deploy.pipeline.inputs import Calibration, calibrate, graph_inputs
from sad_deploy.pipeline.layers import dense_flops, first_layers, total_flops
from sad_deploy.pipeline.model import ModelSource, load_model, resolve_model, scene_for
from sad_deploy.pipeline.run import RunSummary, graph_of, run_artifact

__all__ = [
    "DEFAULT_OUT",
    "DEFAULT_PROFILE",
    "Artifact",
    "Calibration",
    "CompileOptions",
    "CompileResult",
    "ModelSource",
    "Observer",
    "RunSummary",
    "calibrate",
    "compile_model",
    "compile_to",
    "dense_flops",
    "first_layers",
    "graph_inputs",
    "graph_of",
    "is_artifact",
    "load_model",
    "open_artifact",
    "rerender",
    "resolve_model",
    "run_artifact",
    "scene_for",
    "total_flops",
    "write_artifact",
]
