"""The three learned architectures of seed §2.3, as torch modules.

Each network reads the acceleration history on the coarse grid (`plans.models.resample`) with an
LSTM or GRU; the residual's correction network also reads the tuned model's η, the linear response
whose departures (crests, amplitude-dependent phase) it corrects. The outputs are what the ONNX
graph exports (`plans.models.learned.OUTPUTS`); `predict` composes them with the exact MSD model
exactly as `LearnedModel.simulate` does, so training optimises the very prediction labd makes.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from plans.models.kernel import Scalings, simulate_scaled
from plans.models.learned import Architecture
from plans.models.msd import MSDModel
from plans.models.resample import decimate, upsample

ACC_SCALE = 3.0
"""m/s²: the acceleration limit, so network inputs are of order one."""

# Bounds of the tuning outputs: a factor within exp(±bound) of nominal, the delay within (0, max).
FREQUENCY_BOUND = 0.3
DAMPING_BOUND = math.log(4.0)
GAIN_BOUND = 0.5
FILL_HEIGHT_BOUND = 0.2
MAX_DELAY_S = 0.1
INITIAL_DELAY_LOGIT = -3.0  # 0.1 s·sigmoid(−3) ≈ 5 ms: near the nominal zero, with a gradient


class Hyperparameters(BaseModel):
    """Network layout, optimiser and loss weights (the seed's Optuna search space, §2.3)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    cell: Literal["lstm", "gru"] = "gru"
    hidden: int = Field(default=32, ge=2, le=512)
    layers: int = Field(default=1, ge=1, le=4)
    dropout: float = Field(default=0.0, ge=0.0, lt=1.0)
    learning_rate: float = Field(default=3e-3, gt=0.0, le=1.0, description="initial")
    batch_size: int = Field(default=64, ge=1, le=4096)
    decimation: int = Field(default=5, ge=1, le=50, description="controller samples per step")
    loss: Literal["samples", "trials"] = Field(
        default="trials", description="Eq. 12 over all samples pooled, or per trial (the mean "
        "of each trial's RMSE, squared: what Table 1 reports, every trial weighing the same)")
    # Small: at 1e-2 the pull on the twin's damping (log 0.55)² outweighed the data term.
    scaling_weight: float = Field(default=1e-4, ge=0.0,
                                  description="pulls the tuning scalings towards nominal")
    magnitude_weight: float = Field(default=1e-2, ge=0.0,
                                    description="penalises the residual's size")
    roughness_weight: float = Field(default=1e-1, ge=0.0,
                                    description="penalises the residual's step-to-step change")


def _recurrent(h: Hyperparameters, inputs: int) -> nn.Module:
    cell = nn.LSTM if h.cell == "lstm" else nn.GRU
    return cell(inputs, h.hidden, h.layers, batch_first=True,
                dropout=h.dropout if h.layers > 1 else 0.0)


class Encoder(nn.Module):
    """A recurrent pass over `inputs` channels of order one: (B, T, inputs) → (B, T, hidden)."""

    def __init__(self, h: Hyperparameters, inputs: int = 1) -> None:
        super().__init__()
        self.rnn = _recurrent(h, inputs)
        self.cell, self.layers, self.hidden = h.cell, h.layers, h.hidden

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Explicit zero initial states keep the exported graph valid for any batch size.
        h0 = x.new_zeros(self.layers, x.shape[0], self.hidden)
        state = (h0, h0) if self.cell == "lstm" else h0
        out, _ = self.rnn(x, state)
        return out


class SloshNet(nn.Module):
    """One architecture's network; `forward` gives the ONNX outputs for coarse accelerations
    (m/s²) and, for the residual, the tuned model's coarse η (m)."""

    def __init__(self, architecture: Architecture, h: Hyperparameters, eta_scale: float) -> None:
        super().__init__()
        self.architecture = architecture
        self.decimation = h.decimation
        self.register_buffer("eta_scale", torch.tensor(eta_scale, dtype=torch.float32))
        self.encoder = Encoder(h)
        if architecture in ("tuning", "residual"):
            self.tuning_head = nn.Linear(h.hidden, 5)
            # Start at the analytic model: zero weights, and the delay near its nominal zero.
            nn.init.zeros_(self.tuning_head.weight)
            nn.init.zeros_(self.tuning_head.bias)
            with torch.no_grad():
                self.tuning_head.bias[3] = INITIAL_DELAY_LOGIT
        if architecture == "residual":
            # The seed's parallel network: acceleration and the tuned model's η.
            self.residual_encoder = Encoder(h, inputs=2)
        if architecture in ("residual", "blackbox"):
            self.eta_head = nn.Linear(h.hidden, 1)
        if architecture == "residual":
            nn.init.zeros_(self.eta_head.weight)
            nn.init.zeros_(self.eta_head.bias)

    def forward(self, acc: torch.Tensor,
                eta_tuned: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        if self.architecture == "blackbox":
            return (_from_rest(self.encoder, self.eta_head, _channels(acc / ACC_SCALE))
                    * self.eta_scale,)
        scalings = self.scalings(acc)
        if self.architecture == "tuning":
            return (scalings,)
        if eta_tuned is None:
            raise ValueError("the residual network needs the tuned model's η")
        return scalings, self.correction(acc, eta_tuned)

    def scalings(self, acc: torch.Tensor) -> torch.Tensor:
        """(B, 5) bounded scalings (`plans.models.kernel.SCALING_NAMES` order), constant per
        trajectory, from the whole history (the last state alone has forgotten the motion after
        a long rest)."""
        raw = self.tuning_head(self.encoder(_channels(acc / ACC_SCALE)).mean(dim=1))
        return torch.stack([
            torch.exp(FREQUENCY_BOUND * torch.tanh(raw[:, 0])),
            torch.exp(DAMPING_BOUND * torch.tanh(raw[:, 1])),
            torch.exp(GAIN_BOUND * torch.tanh(raw[:, 2])),
            MAX_DELAY_S * torch.sigmoid(raw[:, 3]),
            torch.exp(FILL_HEIGHT_BOUND * torch.tanh(raw[:, 4])),
        ], dim=-1)

    def correction(self, acc: torch.Tensor, eta_tuned: torch.Tensor) -> torch.Tensor:
        """Δη (m, B × T coarse) from the acceleration (m/s²) and the tuned model's η (m)."""
        x = _channels(acc / ACC_SCALE, eta_tuned / self.eta_scale)
        return _from_rest(self.residual_encoder, self.eta_head, x) * self.eta_scale


def _from_rest(encoder: Encoder, head: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """`head(encoder(x))` (B, T) less its value for a flask at rest (all-zero inputs): with no
    motion there is no slosh, and the biases must not invent a constant η that a small
    trajectory's peak would then carry."""
    out = head(encoder(torch.cat([x, torch.zeros_like(x[:1])]))).squeeze(-1)
    return out[:-1] - out[-1:]


def _channels(*series: torch.Tensor) -> torch.Tensor:
    """(B, T) series stacked as the channels of a recurrent input, (B, T, len(series))."""
    return torch.stack(series, dim=-1)


def eta_scale(model: MSDModel) -> float:
    """η (m) of the static tilt at the acceleration limit, L·a_max/(2g): the outputs' unit."""
    return model.tank.length * ACC_SCALE / (2.0 * model.g)


def predict(net: SloshNet, model: MSDModel, acc: torch.Tensor,
            dt: float) -> dict[str, torch.Tensor]:
    """η (m, float64) for controller-rate accelerations `acc` (B, T) m/s², and the network's
    outputs by name, as `LearnedModel.simulate` computes them; for the residual also
    "eta_tuned", the tuned model's η before the correction."""
    factor = net.decimation
    coarse = decimate(acc, factor, torch).to(torch.float32)
    n = acc.shape[-1]
    if net.architecture == "blackbox":
        (eta,) = net(coarse)
        return {"eta": upsample(eta.to(torch.float64), factor, n, torch)}
    outputs = {"scalings": net.scalings(coarse)}
    s = outputs["scalings"].to(torch.float64)
    eta = simulate_scaled(model, acc.to(torch.float64),
                          Scalings(*(s[:, i] for i in range(s.shape[1]))), dt, torch)
    if net.architecture == "residual":
        outputs["eta_tuned"] = eta
        # The correction reads the tuned η as an input, not as something to reshape.
        tuned = decimate(eta.detach(), factor, torch).to(torch.float32)
        outputs["delta_eta"] = net.correction(coarse, tuned)
        eta = eta + upsample(outputs["delta_eta"].to(torch.float64), factor, n, torch)
    return {**outputs, "eta": eta}


def regularisation(net: SloshNet, outputs: dict[str, torch.Tensor],
                   h: Hyperparameters) -> torch.Tensor:
    """The non-data terms of the loss, in units of the normalised η²: scalings away from nominal
    (log factors and delay / its bound), and the residual's size and roughness."""
    total = torch.zeros((), dtype=torch.float64, device=net.eta_scale.device)
    if "scalings" in outputs:
        s = outputs["scalings"].to(torch.float64)
        factors = torch.log(s[:, [0, 1, 2, 4]])
        total = total + h.scaling_weight * ((factors**2).sum(-1)
                                            + (s[:, 3] / MAX_DELAY_S) ** 2).mean()
    if "delta_eta" in outputs:
        delta = outputs["delta_eta"].to(torch.float64) / net.eta_scale
        total = total + h.magnitude_weight * (delta**2).mean()
        total = total + h.roughness_weight * (torch.diff(delta, dim=-1) ** 2).mean()
    return total
