"""Training of the STA network in torch (paper §2.1, Fig. 6): the only module that imports it.

``dynobs train sta`` (:mod:`.train`) imports this inside the command; the classifier and
every other command read the exported :class:`~.network.NumpyNet`, so torch is a training
dependency only.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np
import torch

from .network import NetworkConfig, NumpyNet, TrainResult, network_inputs


class StaNet(torch.nn.Module):
    """v_r, y1, y2 (already normalised) -> logit of P(dynamic)."""

    def __init__(self, hidden_units: int) -> None:
        super().__init__()
        self.hidden = torch.nn.Linear(3, hidden_units)
        self.out = torch.nn.Linear(hidden_units, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(torch.tanh(self.hidden(x))).squeeze(-1)



def train_network(
    inputs: np.ndarray,
    targets: np.ndarray,
    config: NetworkConfig | None = None,
    progress: Callable[[int], None] | None = None,
    meta: dict[str, Any] | None = None,
) -> TrainResult:
    """Fit P(dynamic | v_r, y1, y2) by full-batch RPROP (§2.1).

    `inputs` is (N, 3) raw [v_r, y1, y2] (counts are clipped here), `targets` the (N,) tags
    0 static / 1 dynamic. Deterministic: fixed seed, deterministic algorithms, one thread.
    `progress(epoch)` is called after every epoch (the CLI's tqdm bar).
    """
    config = config or NetworkConfig()
    x = network_inputs(inputs[:, 0], inputs[:, 1:], config.max_count)
    t = np.asarray(targets, dtype=float).reshape(-1)
    if x.shape[0] != t.shape[0] or x.shape[0] == 0:
        raise ValueError(f"inputs and targets must be non-empty and the same length, got "
                         f"{x.shape[0]} and {t.shape[0]}")
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale[scale < 1e-9] = 1.0

    threads = torch.get_num_threads()
    deterministic = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    try:
        torch.manual_seed(config.seed)
        net = StaNet(config.hidden_units).double()
        xt = torch.from_numpy((x - mean) / scale)
        tt = torch.from_numpy(t)
        opt = torch.optim.Rprop(net.parameters(), lr=config.lr)
        loss_fn = torch.nn.BCEWithLogitsLoss()
        curve = np.empty(config.epochs)
        for epoch in range(config.epochs):
            opt.zero_grad()
            loss = loss_fn(net(xt), tt)
            loss.backward()
            opt.step()
            curve[epoch] = float(loss.detach())
            if progress is not None:
                progress(epoch)
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)

    info = {"config": asdict(config), **(meta or {})}
    exported = NumpyNet(
        w1=net.hidden.weight.detach().numpy().T.copy(),
        b1=net.hidden.bias.detach().numpy().copy(),
        w2=net.out.weight.detach().numpy().reshape(-1).copy(),
        b2=float(net.out.bias.detach()),
        input_mean=mean,
        input_scale=scale,
        max_count=config.max_count,
        meta=json.dumps(info, sort_keys=True),
    )
    return TrainResult(net=exported, error_curve=curve)


def torch_probability(net: NumpyNet, v_r: np.ndarray | float, voc: np.ndarray) -> np.ndarray:
    """The same forward pass in torch, from the exported weights (to compare with numpy)."""
    x = network_inputs(np.asarray(v_r), voc, net.max_count)
    module = StaNet(net.w1.shape[1]).double()
    with torch.no_grad():
        module.hidden.weight.copy_(torch.from_numpy(net.w1.T))
        module.hidden.bias.copy_(torch.from_numpy(net.b1))
        module.out.weight.copy_(torch.from_numpy(net.w2[None, :]))
        module.out.bias.fill_(net.b2)
        z = module(torch.from_numpy((x - net.input_mean) / net.input_scale))
        return torch.sigmoid(z).numpy()
