"""`fastvg memory export-model OUT`: the learned model as one ONNX file (see fastvg.export)."""

from __future__ import annotations

import argparse

from fastvg.interfaces.options import add_memory_option, add_model_options


def add_export_model_arguments(q: argparse.ArgumentParser) -> None:
    """The sub-command's arguments (memory_commands wires the sub-command itself)."""
    q.add_argument(
        "out",
        help="model.zip (ONNX model + labels + example), model.onnx (labels in its metadata) "
        "or a folder for the bundle's files",
    )
    add_memory_option(q)
    add_model_options(q)


def cmd_export_model(args: argparse.Namespace) -> int:
    """Export the memory's learned model (encoder + prototypes + confidence) as ONNX."""
    from fastvg.agent import Agent
    from fastvg.config import Settings
    from fastvg.export import export_model

    with Agent.open(args.memory, Settings(encoder=args.encoder, head=args.head)) as agent:
        bundle = export_model(agent)
    written = bundle.write(args.out)
    print(
        f"Exported the model of {len(bundle.labels)} labels ({', '.join(bundle.labels)}) to "
        f"{', '.join(str(p) for p in written)}; its scores match fastvg's within {bundle.checked_error:.1e}."
    )
    return 0
