"""A model file -> the layers the encrypted server computes -> a Program -> a compiled plan.

`export_program` is `export.to_program.export_layers` under one `ExportConfig`, so that every
command builds a model's Program alike and any measured Program can be rebuilt from the
settings its JSON records. `compile_model` saves the Program with `export.json`: the model,
the export settings, the activation choices and the compiled plan's summary.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from ciphernav.config import CKKSConfig, ExportConfig, to_dict
from ciphernav.export.networks import server_layers
from ciphernav.export.to_program import ExportReport, export_layers
from ciphernav.fhe import program as prog
from ciphernav.fhe.compile import Plan
from ciphernav.fhe.compile import compile as compile_program
from ciphernav.models.teacher import INPUT_SHAPE
from ciphernav.pipeline.errors import PipelineError
from ciphernav.pipeline.frames import calibration_frames
from ciphernav.pipeline.log import SILENT, Log
from ciphernav.provenance import write_json
from ciphernav.rl.networks import load_network
from ciphernav.sim.evaluation import BUILTIN, EnvFactory


@dataclass(frozen=True)
class ExportedModel:
    """A model file's Program, what the export chose, the torch layers it came from (the
    reference for encrypted outputs) and the file's info (at least `kind`)."""

    program: prog.Program
    report: ExportReport
    layers: list[nn.Module]
    info: dict[str, Any]


def server_network(model: Path, head: bool = True) -> tuple[list[nn.Module], dict[str, Any]]:
    """The torch layers the encrypted server computes for a model file (with its action head
    `<stem>_head.pt` when `head` and one exists), and the file's info."""
    net, head_net, info = load_network(model, head)
    return server_layers(net, head_net), info


def export_program(layers: Sequence[nn.Module], input_shape: Sequence[int],
                   calibration: np.ndarray, config: ExportConfig
                   ) -> tuple[prog.Program, ExportReport]:
    """The Program of `layers`, its activations calibrated on `calibration` (N, *input_shape)."""
    return export_layers(layers, input_shape, calibration, margin=config.margin,
                         tanh_tolerance=config.tanh_tolerance,
                         relu_target_mae=config.relu_target_mae,
                         tanh_margin=config.tanh_margin,
                         relu_equalize=config.relu_equalize)


def export_model(model: Path, config: ExportConfig, head: bool = True,
                 world: EnvFactory = BUILTIN) -> ExportedModel:
    """The Program of a model file, calibrated on the frames it sees in training-side worlds
    of `world`."""
    layers, info = server_network(model, head)
    program, report = export_program(layers, INPUT_SHAPE,
                                     calibration_frames(model, config, world), config)
    return ExportedModel(program, report, layers, info)


def plan_line(plan: Plan) -> str:
    """One line on a compiled plan: ring, depth, rotation keys, bootstraps."""
    p = plan.params
    return (f"ring 2^{p.ring_dim.bit_length() - 1}, depth {p.depth}, "
            f"{len(plan.rotations)} rotation keys, "
            f"{sum(s.kind == 'bootstrap' for s in plan.steps)} bootstraps")


def check_plan(program: prog.Program, plan: Plan, commands: int) -> int:
    """A Program that is to answer a plan of `commands` (lateral, vertical) commands must
    output 2 `commands` values, in one ciphertext of the compiled plan; the slots it leaves
    free there."""
    values = int(np.prod(program.shapes()[-1]))
    if values != 2 * commands:
        raise PipelineError(f"the model answers {values} values, a plan of {commands} "
                            f"commands is {2 * commands}: distil it with --plan {commands}")
    if values > plan.params.slots:
        raise PipelineError(f"a plan of {commands} commands needs {values} slots, the "
                            f"ciphertext of ring {plan.params.ring_dim} has {plan.params.slots}")
    return plan.params.slots - values


def compile_model(model: Path, out: Path, config: ExportConfig, ckks: CKKSConfig,
                  head: bool = True, log: Log = SILENT, commands: int = 0,
                  world: EnvFactory = BUILTIN) -> Plan:
    """The model's Program saved in `out` with export.json (its export settings, activation
    choices, the world it was calibrated in and the compiled plan's summary); returns the plan.
    With `commands` > 0 the model must answer a plan of that many commands (`check_plan`),
    else nothing is written."""
    log.info(f"exporting {model} (calibrating on training-side worlds of {world.name})")
    exported = export_model(model, config, head, world)
    plan = compile_program(exported.program, ckks)
    if commands > 0:
        check_plan(exported.program, plan, commands)
    prog.save(exported.program, out)
    write_json(out / "export.json", {"model": str(model), "kind": exported.info["kind"],
                                     "calibration_world": world.name, **to_dict(config),
                                     "activations": exported.report.layers,
                                     "plan": plan.summary()})
    log.info(f"Program -> {out}: {plan_line(plan)}")
    return plan
