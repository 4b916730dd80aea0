"""Exporting a trained network to ONNX with its model card in the metadata.

The exporter is torch's TorchScript-based one (`dynamo=False`): it works offline with what the
`train` extra installs, where the newer torch.export-based exporter also needs `onnxscript`. Batch
and time axes are dynamic.
"""

from __future__ import annotations

import platform
import warnings
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import onnx
import onnxruntime
import torch

from plans.learning.dataset import Dataset
from plans.learning.networks import Hyperparameters, SloshNet
from plans.models.learned import CARD_KEY, INPUTS, OUTPUTS, ModelCard, card_json

OPSET = 17


def versions() -> dict[str, str]:
    """The software that made a model, for its card."""
    try:
        labd_version = version("labd")
    except PackageNotFoundError:  # running from a source tree that is not installed
        labd_version = "unknown"
    return {"labd": labd_version, "torch": torch.__version__, "onnx": onnx.__version__,
            "onnxruntime": onnxruntime.__version__, "python": platform.python_version()}


def make_card(name: str, net: SloshNet, data: Dataset, hyper: Hyperparameters,
              metrics: dict[str, float], extra: dict[str, Any] | None = None) -> ModelCard:
    """The model card of `net` trained on `data` with `hyper`."""
    model = data.model
    return ModelCard(
        name=name, architecture=net.architecture, dt=data.dt, decimation=net.decimation,
        tank=data.tank, fluid=data.fluid,
        msd={"n_modes": model.n_modes, "c1": model.c1, "n1": model.n1, "g": model.g},
        dataset={"path": str(data.path), "sha256": data.sha256, "splits": data.split_counts()},
        hyperparameters={**hyper.model_dump(), **(extra or {})}, metrics=metrics,
        versions=versions(), created_utc=datetime.now(UTC).isoformat(timespec="seconds"),
    )


def export_onnx(net: SloshNet, card: ModelCard, path: Path) -> Path:
    """Write `net` (on the CPU, eval mode) as ONNX with `card` in its metadata."""
    net = net.to("cpu").eval()
    inputs = INPUTS[net.architecture]
    example = tuple(torch.zeros(2, 16, dtype=torch.float32) for _ in inputs)
    outputs = OUTPUTS[net.architecture]
    axes = {name: {0: "batch", 1: "time"} for name in inputs}
    for name in outputs:
        axes[name] = {0: "batch"} if name == "scalings" else {0: "batch", 1: "time"}
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        # The legacy exporter announces its deprecation and warns about RNN batch sizes, which
        # the explicit initial states of `Encoder` already handle.
        warnings.simplefilter("ignore")
        torch.onnx.export(net, example, str(path), input_names=list(inputs),
                          output_names=list(outputs), dynamic_axes=axes, opset_version=OPSET,
                          dynamo=False)
    proto = onnx.load(str(path))
    entry = proto.metadata_props.add()
    entry.key, entry.value = CARD_KEY, card_json(card)
    proto.producer_name = "labd"
    onnx.save(proto, str(path))
    return path
