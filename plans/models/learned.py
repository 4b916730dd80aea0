"""Learned sloshing models at inference: an ONNX network run with onnxruntime (no torch).

A model file is what `labd model train` exports (seed §2.3): a recurrent network over the
acceleration history, on a coarse grid (`decimation` controller samples per step), and a model card
(`labd.model/1`, JSON in the ONNX metadata under `labd.model`). Three architectures:

- `tuning`: the network gives per-trajectory scalings of the MSD model (`plans.models.kernel`), and
  η is the analytic model run exactly with them;
- `residual`: the same, plus a correction Δη from a parallel network that reads the acceleration
  and the tuned model's η (input `eta_tuned`; a graph that takes only `acc` is also accepted);
- `blackbox`: the network gives η itself.

`LearnedModel.simulate(acc, dt)` has `MSDModel.simulate`'s interface: η (m) for accelerations
(m/s², last axis time, leading axes a batch) every `dt` s, the flask at rest before the first
sample.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
import onnxruntime as ort
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from plans.models.kernel import SCALING_NAMES, Scalings, simulate_scaled
from plans.models.modal_filter import as_signal
from plans.models.msd import Fluid, MSDModel, Tank
from plans.models.resample import decimate, upsample

CARD_SCHEMA = "labd.model/1"
CARD_KEY = "labd.model"
"""The ONNX metadata key whose value is the model card's JSON."""

Architecture = Literal["tuning", "residual", "blackbox"]
OUTPUTS: dict[str, tuple[str, ...]] = {
    "tuning": ("scalings",),
    "residual": ("scalings", "delta_eta"),
    "blackbox": ("eta",),
}
"""The ONNX graph's outputs per architecture."""
INPUTS: dict[str, tuple[str, ...]] = {
    "tuning": ("acc",),
    "residual": ("acc", "eta_tuned"),
    "blackbox": ("acc",),
}
"""The ONNX graph's inputs per architecture, each (B, T) on the coarse grid: "acc" (m/s²), and
"eta_tuned" (m), the tuned MSD model's η, which the residual's correction reads."""


class ModelCardError(ValueError):
    """A file that is not a labd model, or one made for another station."""


class ModelCard(BaseModel):
    """What a learned model is and where it came from, stored in its ONNX metadata."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    schema_: Literal["labd.model/1"] = Field(default=CARD_SCHEMA, alias="schema")
    name: str = Field(min_length=1)
    architecture: Architecture
    dt: float = Field(gt=0, description="controller sample period the model takes (s)")
    decimation: int = Field(ge=1, description="controller samples per network step")
    tank: Tank
    fluid: Fluid
    msd: dict[str, float] = Field(description="analytic model parameters: n_modes, c1, n1, g")
    dataset: dict[str, Any] = Field(description="path, sha256, split counts")
    hyperparameters: dict[str, Any]
    metrics: dict[str, float] = Field(description="validation Table 1 means (mm, %)")
    versions: dict[str, str]
    created_utc: str

    def analytic_model(self) -> MSDModel:
        """The MSD model that the tuning and residual architectures scale."""
        return MSDModel(tank=self.tank, fluid=self.fluid, n_modes=int(self.msd["n_modes"]),
                        c1=self.msd["c1"], n1=self.msd["n1"], g=self.msd["g"])

    def check_station(self, *, tank: Tank | None = None, fluid: Fluid | None = None,
                      dt: float | None = None) -> None:
        """Raise ModelCardError unless the card was made for this tank, fluid and dt."""
        for field, expected in (("tank", tank), ("fluid", fluid)):
            if expected is not None and getattr(self, field) != expected:
                raise ModelCardError(
                    f"model {self.name!r} was trained for {field} "
                    f"{getattr(self, field).model_dump()}, not this station's "
                    f"{expected.model_dump()}")
        if dt is not None and not math.isclose(dt, self.dt, rel_tol=1e-9):
            raise ModelCardError(f"model {self.name!r} takes dt = {self.dt} s, not {dt} s")


def read_card(session: ort.InferenceSession, source: str) -> ModelCard:
    """The model card in an ONNX model's metadata, or ModelCardError naming `source`."""
    entries = session.get_modelmeta().custom_metadata_map
    if CARD_KEY not in entries:
        raise ModelCardError(f"{source}: not a labd model (no {CARD_KEY!r} metadata)")
    try:
        return ModelCard.model_validate_json(entries[CARD_KEY])
    except ValidationError as exc:
        raise ModelCardError(f"{source}: invalid model card: {exc}") from exc


class LearnedModel:
    """A learned model loaded from an ONNX file, run with onnxruntime on `threads` threads."""

    def __init__(self, card: ModelCard, session: ort.InferenceSession, source: str) -> None:
        self.card = card
        self.session = session
        self.source = source
        self.analytic = card.analytic_model()
        outputs = tuple(o.name for o in session.get_outputs())
        if outputs != OUTPUTS[card.architecture]:
            raise ModelCardError(f"{source}: a {card.architecture} model has outputs "
                                 f"{OUTPUTS[card.architecture]}, this one {outputs}")
        self.inputs = tuple(i.name for i in session.get_inputs())
        if self.inputs not in (INPUTS[card.architecture], ("acc",)):
            raise ModelCardError(f"{source}: a {card.architecture} model has inputs "
                                 f"{INPUTS[card.architecture]}, this one {self.inputs}")

    @classmethod
    def load(cls, path: str | Path, *, tank: Tank | None = None, fluid: Fluid | None = None,
             dt: float | None = None, threads: int = 1) -> LearnedModel:
        """Load `path`, refusing a file that is not a labd model, or one whose card does not
        match the given tank, fluid or controller dt (s)."""
        path = Path(path)
        if not path.is_file():
            raise ModelCardError(f"{path}: no such model file")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        try:
            session = ort.InferenceSession(str(path), options,
                                           providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
            raise ModelCardError(f"{path}: not an ONNX model ({exc})") from exc
        card = read_card(session, str(path))
        card.check_station(tank=tank, fluid=fluid, dt=dt)
        return cls(card, session, str(path))

    @property
    def name(self) -> str:
        return self.card.name

    def metadata(self) -> dict[str, Any]:
        """The model card as JSON-ready data, for recordings and results."""
        return {"source": self.source, **self.card.model_dump(mode="json", by_alias=True)}

    def network(self, acc: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """The ONNX graph's raw outputs for accelerations `acc` (B, T) on the controller grid,
        and for the residual also "eta_tuned" (m, B × T): the tuned model's η it corrects."""
        coarse = decimate(acc, self.card.decimation, np).astype(np.float32)
        if "eta_tuned" not in self.inputs:
            values = self.session.run(None, {"acc": coarse})
            return {name: np.asarray(value, dtype=np.float64)
                    for name, value in zip(OUTPUTS[self.card.architecture], values, strict=True)}
        # Two passes: the scalings (which read only the acceleration) make the tuned η, which
        # the correction then reads.
        feeds = {"acc": coarse, "eta_tuned": np.zeros_like(coarse)}
        (scalings,) = self.session.run(["scalings"], feeds)
        scalings = np.asarray(scalings, dtype=np.float64)
        tuned = simulate_scaled(self.analytic, acc, _scalings(scalings), self.card.dt, np)
        feeds["eta_tuned"] = decimate(tuned, self.card.decimation, np).astype(np.float32)
        (delta,) = self.session.run(["delta_eta"], feeds)
        return {"scalings": scalings, "delta_eta": np.asarray(delta, dtype=np.float64),
                "eta_tuned": tuned}

    def scalings(self, acc: ArrayLike) -> Scalings | None:
        """Per-trajectory scalings of the MSD model (tuning and residual), else None."""
        if self.card.architecture == "blackbox":
            return None
        signal = as_signal(acc)
        return _scalings(self.network(signal.reshape(-1, signal.shape[-1]))["scalings"])

    def simulate(self, acc: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Wave height η (m) for accelerations `acc` (m/s², last axis time) every `dt` s."""
        self.card.check_station(dt=dt)
        signal = as_signal(acc)
        shape = signal.shape
        batch = signal.reshape(-1, shape[-1])
        outputs = self.network(batch)
        factor, n = self.card.decimation, shape[-1]
        if self.card.architecture == "blackbox":
            eta = upsample(outputs["eta"], factor, n, np)
        else:
            eta = outputs.get("eta_tuned")
            if eta is None:
                eta = simulate_scaled(self.analytic, batch, _scalings(outputs["scalings"]), dt,
                                      np)
            if self.card.architecture == "residual":
                eta = eta + upsample(outputs["delta_eta"], factor, n, np)
        return eta.reshape(shape)


def _scalings(raw: NDArray[np.float64]) -> Scalings:
    """The network's (B, 5) output as named scalings."""
    return Scalings(*(raw[:, i] for i in range(len(SCALING_NAMES))))


def card_json(card: ModelCard) -> str:
    """The card as stored in the ONNX metadata."""
    return json.dumps(card.model_dump(mode="json", by_alias=True), sort_keys=True)
