"""``lyapunav export``: an agent's actor as an ONNX graph or as safetensors weights."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from lyapunav.cli.common import option_error
from lyapunav.onnx_export import (
    OPSET,
    actor_mlp,
    annotated_onnx,
    earlier_export,
    export_actor,
    layout_record,
)
from lyapunav.policies import HostPolicy, load_policy, onnx_policy

console = Console()

#: The file suffix of each format: ``analyze`` and the other commands know an ONNX actor by it.
SUFFIXES = {"onnx": ".onnx", "safetensors": ".safetensors"}

EXPORT_HELP = (
    "Write the actor of AGENT for other tools: --format onnx (input observation [N, 4] float32, "
    "x, y, theta, RelPos, the batch dynamic; output action [N, 1], the steering direction in "
    f"radians; the input scaling and the direction encoding inside the graph; opset {OPSET}) or "
    "--format safetensors (the actor's weights, its structure in the header's metadata).\n\n"
    "AGENT is an agent folder, a Stable-Baselines3 zip or an ONNX file; 'lyapunav analyze "
    "actor.onnx' (and simulate, falsify, compare) then read the graph back as the same compiled "
    "policy. For an ONNX AGENT, --observation, --batch and --action-scale say what its graph "
    "does not: an MLP-shaped graph is written again in this layout, any other one is copied with "
    "them in its metadata. OUT must be new or an earlier export, which is then replaced."
)


def export_command(
    agent: Annotated[
        str, typer.Argument(help="Agent folder or agent.json, Stable-Baselines3 zip or ONNX file.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The file to write.")],
    file_format: Annotated[str, typer.Option("--format", help="onnx or safetensors.")] = "onnx",
    opset: Annotated[int, typer.Option(help="ONNX opset of the graph.")] = OPSET,
    observation: Annotated[
        str | None,
        typer.Option(
            help="ONNX AGENT: the observation values its input takes, in its order "
            "(default: its metadata's, else x,y,theta,rel_pos)."
        ),
    ] = None,
    batch: Annotated[
        str | None,
        typer.Option(help="ONNX AGENT: its batch axis, first or last (default: inferred)."),
    ] = None,
    action_scale: Annotated[
        float | None,
        typer.Option(help="ONNX AGENT: multiplies its output (e.g. 3.14159 for [-1, 1])."),
    ] = None,
) -> None:
    """The actor of AGENT as ONNX or safetensors; see EXPORT_HELP."""

    if file_format not in SUFFIXES:
        raise option_error("--format", f"must be onnx or safetensors, got {file_format!r}")
    if out.suffix != SUFFIXES[file_format]:
        raise option_error(
            "--out", f"must end in {SUFFIXES[file_format]} for --format {file_format}"
        )
    if (out.exists() or out.is_symlink()) and not earlier_export(out):
        raise option_error(
            "--out",
            f"{out} exists and is no earlier export of lyapunav to replace; give a new file",
        )
    layout = layout_record(observation, batch, action_scale)
    if not agent.endswith(".onnx"):
        if layout:
            raise option_error(
                f"--{next(iter(layout)).replace('_', '-')}", "only for an ONNX AGENT"
            )
        policy = load_policy(agent)
    else:
        policy = onnx_policy(agent, observation, batch, action_scale)
    if isinstance(policy, HostPolicy):  # an ONNX graph that is not MLP-shaped
        if file_format != "onnx":
            raise option_error(
                "--format", f"{agent} is not MLP-shaped: it can only be copied as onnx"
            )
        annotated_onnx(agent, out, layout)
        console.print(
            f"wrote {out} (the graph of {agent}, not MLP-shaped, with {layout or 'no options'})",
            soft_wrap=True,
        )
        return
    mlp = actor_mlp(policy)
    export_actor(policy, out, file_format, opset)
    sizes = [int(mlp.actor_params["layers"][0][0].shape[0])]
    sizes += [int(kernel.shape[1]) for kernel, _ in mlp.actor_params["layers"]]
    what = f"opset {opset}, " if file_format == "onnx" else ""
    console.print(
        f"wrote {out} ({what}{'-'.join(map(str, sizes))} {mlp.activation}, output {mlp.output})",
        soft_wrap=True,
    )


def register(root: typer.Typer) -> None:
    root.command("export", help=EXPORT_HELP)(export_command)
