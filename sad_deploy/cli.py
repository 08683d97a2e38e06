"""`sad-deploy`: a thin typer layer over `sad_deploy.pipeline`.

A `SadDeployError` prints one line, ``error: ...``, and exits with code 2; any other exception
is a bug and keeps its traceback.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console

from sad_deploy.cli_render import print_run, progress_observer
from sad_deploy.errors import SadDeployError

F = TypeVar("F", bound=Callable[..., Any])

app = typer.Typer(
    name="sad-deploy",
    help="Compile the SAD spiking driving network onto neuromorphic hardware and report "
    "its energy and latency.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
profiles_app = typer.Typer(help="List, show and validate hardware profiles.", no_args_is_help=True)
app.add_typer(profiles_app, name="profiles")

out_console = Console(highlight=False, soft_wrap=True)
err_console = Console(stderr=True, highlight=False, soft_wrap=True)


def handles_errors(fn: F) -> F:
    """Turn a `SadDeployError` into ``error: ...`` on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except SadDeployError as err:
            message = str(err).replace("\n", " ")
            print(f"error: {message}", file=sys.stderr)
            raise typer.Exit(2) from None
        except (MemoryError, RuntimeError) as err:
            if not _out_of_memory(err):
                raise
            print(f"error: out of memory ({_first_line(err)}); this machine has too little RAM "
                  "for the model at this size: use a smaller config or a larger machine",
                  file=sys.stderr)  # fmt: skip
            raise typer.Exit(3) from None

    return wrapper  # type: ignore[return-value]


def _out_of_memory(err: BaseException) -> bool:
    """Whether ``err`` is an allocation failure (Python's or torch's allocator)."""
    return isinstance(err, MemoryError) or "can't allocate memory" in str(err)


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0][:200] if text else type(err).__name__


ModelArg = Annotated[
    str | None,
    typer.Argument(help="Model directory, config YAML or shipped name (default: models/tiny)."),
]
ProfileOpt = Annotated[
    str, typer.Option("--profile", "-p", help="Hardware profile name or YAML path.")
]


@app.command()
@handles_errors
def compile(
    model: ModelArg = None,
    profile: ProfileOpt = "loihi2",
    out: Annotated[Path, typer.Option("--out", "-o", help="Artifact directory.")] = Path("build"),
    weights: Annotated[Path | None, typer.Option(help="Weights file (safetensors).")] = None,
    scene: Annotated[Path | None, typer.Option(help="Scene file (save_scene).")] = None,
    seed: Annotated[int | None, typer.Option(help="Use synthetic scene of this seed.")] = None,
    backend: Annotated[str, typer.Option(help="Executor backend: dense or event.")] = "dense",
    fallback_profile: Annotated[
        str | None, typer.Option(help="Profile that supplies values this profile leaves null.")
    ] = None,
    chips: Annotated[
        int | None, typer.Option(min=1, help="Chips the system may use (default: the profile's).")
    ] = None,
    multiplex_batch: Annotated[
        bool, typer.Option(help="Run a layer's images one after another on the same cores.")
    ] = False,
) -> None:
    """Compile MODEL for a profile and write the artifact directory (report.json/md/html)."""
    from sad_deploy.pipeline import CompileOptions, compile_to

    options = CompileOptions(
        model=model,
        weights=weights,
        profile=profile,
        scene=scene,
        seed=seed,
        backend=backend,
        fallback_profile=fallback_profile,
        chips=chips,
        multiplex_batch=multiplex_batch,
    )
    with progress_observer(err_console) as observer:
        path, result = compile_to(options, out, observer)
    report = result.report
    for w in report.warnings:
        err_console.print(f"[bold red]warning:[/] {w}")
    print_run(out_console, report.plan, report.energy, report.latency)
    p = report.placement
    out_console.print(f"cores {p.cores_used} on {p.chips_used} chips of {report.profile.name}")
    out_console.print(f"wrote {path} (report.json, report.md, report.html)")


@app.command()
@handles_errors
def run(
    artifact: Annotated[Path, typer.Argument(help="Artifact directory from `compile`.")],
    scene: Annotated[Path | None, typer.Option(help="Scene file (save_scene).")] = None,
    seed: Annotated[int | None, typer.Option(help="Use synthetic scene of this seed.")] = None,
    backend: Annotated[str | None, typer.Option(help="Executor backend.")] = None,
) -> None:
    """Run a compiled artifact on a scene; print the plan, its energy and latency."""
    from sad_deploy.pipeline import run_artifact

    if scene is not None and seed is not None:
        raise typer.BadParameter("give --scene or --seed, not both")
    summary = run_artifact(artifact, scene, seed, backend)
    out_console.print(f"scene: {summary.scene}")
    for note in summary.stages:
        err_console.print(f"[yellow]note:[/] {note}")
    print_run(out_console, summary.plan, summary.energy, summary.latency)


@app.command()
@handles_errors
def report(
    artifact: Annotated[Path, typer.Argument(help="Artifact directory from `compile`.")],
) -> None:
    """Re-render report.md and report.html of an artifact from its report.json."""
    from sad_deploy.pipeline import rerender

    path = rerender(artifact)
    out_console.print(f"wrote {path / 'report.md'} and {path / 'report.html'}")


@profiles_app.command("list")
@handles_errors
def profiles_list() -> None:
    """List the shipped hardware profiles."""
    from sad_deploy.hwprofile import list_profiles, load_profile

    for name in list_profiles():
        out_console.print(f"{name:22s} {load_profile(name).description or ''}")


@profiles_app.command("show")
@handles_errors
def profiles_show(name: Annotated[str, typer.Argument(help="Profile name or YAML path.")]) -> None:
    """Print a profile, fully resolved (inheritance applied), as YAML."""
    import yaml

    from sad_deploy.hwprofile import load_profile

    data = load_profile(name).model_dump(mode="json", exclude_none=True)
    out_console.print(yaml.safe_dump(data, sort_keys=False).rstrip(), markup=False)


@profiles_app.command("validate")
def profiles_validate(
    paths: Annotated[list[Path], typer.Argument(help="Profile YAML files.")],
) -> None:
    """Validate profile files: exit 0 when all are valid, 2 with one line per problem."""
    from sad_deploy.hwprofile import validate_files

    problems = validate_files(paths)
    for line in problems:
        print(line, file=sys.stderr)
    if problems:
        raise typer.Exit(2)
    out_console.print(f"{len(paths)} profile(s) valid")


@app.command()
@handles_errors
def inspect(
    target: Annotated[str | None, typer.Argument(help="Artifact directory or model.")] = None,
    sources: Annotated[bool, typer.Option(help="Show each node's torch source.")] = False,
) -> None:
    """Print the IR dump and a per-layer table of an artifact or a model."""
    from sad_deploy.cli_render import print_layers
    from sad_deploy.ir import format_graph
    from sad_deploy.pipeline import graph_of

    graph, rep = graph_of(target)
    out_console.print(format_graph(graph, sources=sources, params=False), markup=False)
    print_layers(out_console, graph, rep)


@app.command()
@handles_errors
def export(
    fmt: Annotated[str, typer.Argument(metavar="FORMAT", help="onnx or nir.")],
    target: Annotated[str | None, typer.Argument(help="Artifact directory or model.")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output file.")] = Path("model.onnx"),
) -> None:
    """Export the compiled graph of an artifact or a model to ONNX or NIR."""
    from sad_deploy.cli_render import export_graph

    out_console.print(export_graph(fmt, target, out), markup=False)


@app.command()
@handles_errors
def train(
    out: Annotated[Path, typer.Option("--out", "-o", help="Run directory.")] = Path("runs/tiny"),
    model: Annotated[str, typer.Option(help="Model config name or YAML.")] = "tiny",
    n_train: Annotated[int, typer.Option(help="Synthetic training samples.")] = 600,
    seed: Annotated[int, typer.Option(help="Data and training seed.")] = 0,
    threads: Annotated[int, typer.Option(help="torch threads.")] = 2,
    cache_dir: Annotated[str | None, typer.Option(help="Rendered-sample cache.")] = None,
    resume: Annotated[bool, typer.Option(help="Resume from the last epoch checkpoint.")] = False,
) -> None:
    """Train SAD on synthetic scenes with the three-stage schedule (sad_deploy.train)."""
    from sad_deploy.train import TrainConfig
    from sad_deploy.train import train as run_training

    config = TrainConfig(
        model=model,
        n_train=n_train,
        train_seed=seed,
        seed=seed,
        threads=threads,
        cache_dir=cache_dir,
    )
    weights = run_training(config, out, resume=resume, console=err_console)
    out_console.print(f"weights: {weights}")


@app.command("eval")
@handles_errors
def evaluate(
    weights: Annotated[Path, typer.Argument(help="Weights file (safetensors).")],
    model: Annotated[str, typer.Option(help="Model config name or YAML.")] = "tiny",
    n_samples: Annotated[int, typer.Option(help="Held-out synthetic samples.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of the held-out set.")] = 1,
    cache_dir: Annotated[str | None, typer.Option(help="Rendered-sample cache.")] = None,
) -> None:
    """Evaluate weights on a held-out synthetic set; print the metrics as JSON."""
    import json

    from sad_deploy.train import evaluate_weights

    if not weights.is_file():
        raise typer.BadParameter(f"weights file {weights} does not exist")
    metrics = evaluate_weights(weights, model, n_samples, seed, cache_dir)
    out_console.print(json.dumps(metrics, indent=1, sort_keys=True), markup=False)


def main() -> None:
    """Entry point of ``python -m sad_deploy``."""
    app()
