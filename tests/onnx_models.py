"""Learned-model files with known answers, for the planning tests: ONNX graphs written by hand.

Each is a real labd model file (ONNX with a model card, loaded by `LearnedModel.load` and run by
onnxruntime), whose network is a closed form instead of a trained RNN:

- tuning: scalings = base + slope·mean|a| (constant when slope is 0), so the planner's fixed point
  is known;
- residual: those scalings plus Δη = coefficient·a;
- blackbox: η = coefficient·a. With coefficient −L/(2g) that is the static tilt, whose
  time-optimal plan under eta_max is the kinematic one with a_max = eta_max·2g/L.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from plans.models import EXAMPLE_TANK, MSDModel
from plans.models.kernel import NOMINAL
from plans.models.learned import CARD_KEY, Architecture, ModelCard, card_json

OPSET = 17


def _card(name: str, architecture: Architecture, model: MSDModel, dt: float) -> ModelCard:
    return ModelCard(
        name=name, architecture=architecture, dt=dt, decimation=1, tank=model.tank,
        fluid=model.fluid,
        msd={"n_modes": model.n_modes, "c1": model.c1, "n1": model.n1, "g": model.g},
        dataset={"path": "closed form", "sha256": "0" * 64, "splits": {}},
        hyperparameters={}, metrics={}, versions={"onnx": onnx.__version__},
        created_utc=datetime.now(UTC).isoformat(timespec="seconds"))


def _constant(name: str, value: np.ndarray) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name],
                            value=numpy_helper.from_array(value.astype(np.float32), name))


def write_model(path: Path, architecture: Architecture, *, name: str | None = None,
                scalings: tuple[float, ...] = NOMINAL, slope: tuple[float, ...] = (0.0,) * 5,
                coefficient: float = 0.0, model: MSDModel | None = None,
                dt: float = 0.004) -> Path:
    """Write a closed-form model of `architecture` (see the module docstring) to `path`."""
    model = model or MSDModel(tank=EXAMPLE_TANK)
    nodes: list[onnx.NodeProto] = []
    outputs: list[onnx.ValueInfoProto] = []
    if architecture in ("tuning", "residual"):
        nodes += [
            _constant("base", np.array([scalings])),
            _constant("slope", np.array([slope])),
            helper.make_node("Abs", ["acc"], ["abs_acc"]),
            helper.make_node("ReduceMean", ["abs_acc"], ["mean_abs"], axes=[1], keepdims=1),
            helper.make_node("Mul", ["mean_abs", "slope"], ["moved"]),
            helper.make_node("Add", ["moved", "base"], ["scalings"]),
        ]
        outputs.append(helper.make_tensor_value_info("scalings", TensorProto.FLOAT,
                                                     ["batch", 5]))
    if architecture in ("residual", "blackbox"):
        out = "delta_eta" if architecture == "residual" else "eta"
        nodes += [_constant("coefficient", np.array(coefficient)),
                  helper.make_node("Mul", ["acc", "coefficient"], [out])]
        outputs.append(helper.make_tensor_value_info(out, TensorProto.FLOAT, ["batch", "time"]))
    graph = helper.make_graph(
        nodes, f"closed-form {architecture}",
        [helper.make_tensor_value_info("acc", TensorProto.FLOAT, ["batch", "time"])], outputs)
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    proto.ir_version = 8
    onnx.checker.check_model(proto)
    entry = proto.metadata_props.add()
    entry.key = CARD_KEY
    entry.value = card_json(_card(name or path.stem, architecture, model, dt))
    onnx.save(proto, str(path))
    return path


def static_tilt_coefficient(model: MSDModel) -> float:
    """η per unit acceleration (m per m/s²) of the static tilt, −L/(2g)."""
    return -model.tank.length / (2 * model.g)
