"""The nerf-pytorch MLP as a field, and a loader for nerf-pytorch ``.tar`` checkpoints as they are.

Architecture (nerf-pytorch ``NeRF`` with its defaults): positional encodings
``[x, sin(2^0 x), cos(2^0 x), ..., sin(2^(L-1) x), cos(2^(L-1) x)]`` with L = 10 for points (63
dims) and L = 4 for view directions (27 dims); ``depth`` = 8 ReLU layers of ``width`` = 256 with
the encoded point concatenated back after layer ``skip`` = 4; then either ``alpha_linear`` (density),
``feature_linear`` -> concat encoded direction -> ``views_linears`` (ReLU, width / 2) ->
``rgb_linear``, or, without view directions, one ``output_linear`` (nerf-pytorch still creates an
unused ``views_linears`` then). The raw outputs become
``rgb = sigmoid(raw[:3])`` and ``sigma = relu(raw[3])`` (nerf-pytorch's ``raw2outputs`` with
``raw_noise_std=0``). Parameter names match nerf-pytorch, so its state dicts load unchanged.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from nerfloc_core.fields.base import Field

NETWORK_KEYS = {"coarse": "network_fn_state_dict", "fine": "network_fine_state_dict"}
FUSED_CPU = (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
             and hasattr(torch.ops.mkldnn, "_reorder_linear_weight"))


def uses_onednn(x: torch.Tensor) -> bool:
    """Whether ``dense`` runs oneDNN's fused linear for ``x``: fp32 CPU inference."""
    return FUSED_CPU and x.device.type == "cpu" and x.dtype == torch.float32 and not torch.is_grad_enabled()


def dense(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, relu: bool = False) -> torch.Tensor:
    """``x @ weight.T + bias`` (then ReLU): (n, in) -> (n, out).

    CPU inference uses oneDNN's linear with the bias and ReLU fused into the matrix product (no
    extra passes over the activations); ``weight`` may then be one packed by ``pack_weight``.
    Otherwise ``F.linear``.
    """
    if uses_onednn(x):
        return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "relu" if relu else "none", [], "")
    y = F.linear(x, weight, bias)
    return F.relu(y) if relu else y


def pack_weight(weight: torch.Tensor, rows: int) -> torch.Tensor:
    """``weight`` (out, in) reordered into oneDNN's blocked layout for products with about ``rows`` rows.

    Packing once, instead of letting every call reorder the plain weight, ran a 256-wide layer on
    4096 rows at 1.16-1.2x the speed of the plain one (one thread, a per-layer timing; the renderer
    gain is in BENCHMARKS.md).
    """
    return torch.ops.mkldnn._reorder_linear_weight(weight.detach(), rows)


def positional_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """(n, d) -> (n, d * (1 + 2 * n_freqs)) in nerf-pytorch's order: x, then sin and cos per frequency."""
    freqs = 2.0 ** torch.arange(n_freqs, device=x.device, dtype=x.dtype)
    scaled = x[:, None, :] * freqs[None, :, None]  # (n, n_freqs, d)
    waves = torch.stack([torch.sin(scaled), torch.cos(scaled)], dim=2)  # (n, n_freqs, 2, d)
    return torch.cat([x, waves.reshape(x.shape[0], -1)], dim=-1)


class NeRFMLP(Field):
    """nerf-pytorch's NeRF network: forward(points (n, 3), view_dirs (n, 3)) -> (rgb (n, 3), sigma (n,))."""

    field_type = "nerf_mlp"
    chunk_points = 4096  # measured best on CPU with packed weights among 2k-16k (benchmarks/bench_renderer.py)

    def __init__(self, depth: int = 8, width: int = 256, skip: int = 4, xyz_freqs: int = 10, dir_freqs: int = 4,
                 use_viewdirs: bool = True, output_ch: int = 4):
        super().__init__()
        self.depth, self.width, self.skip = depth, width, skip
        self.xyz_freqs, self.dir_freqs = xyz_freqs, dir_freqs
        self.use_viewdirs, self.output_ch = use_viewdirs, output_ch
        xyz_ch, dir_ch = 3 * (1 + 2 * xyz_freqs), 3 * (1 + 2 * dir_freqs)
        self.pts_linears = nn.ModuleList(
            [nn.Linear(xyz_ch, width)]
            + [nn.Linear(width + xyz_ch if i == skip + 1 else width, width) for i in range(1, depth)]
        )
        # nerf-pytorch creates views_linears even without view directions (then unused, input width only)
        self.views_linears = nn.ModuleList([nn.Linear(width + (dir_ch if use_viewdirs else 0), width // 2)])
        if use_viewdirs:
            self.alpha_linear = nn.Linear(width, 1)
            self.feature_linear = nn.Linear(width, width)
            self.rgb_linear = nn.Linear(width // 2, 3)
        else:
            self.output_linear = nn.Linear(width, output_ch)

    def raw(self, points: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
        """nerf-pytorch's raw network output (n, 4): rgb logits and density before its ReLU.

        With view directions, ``views_linears(cat(feature_linear(h), d))`` is evaluated as one
        product of ``h`` with the folded weights ``W_views[:, :width] @ W_feature`` (stacked with
        ``alpha_linear``) plus one of ``d``: the same function with 1.056 instead of 1.187 MFLOP per
        point.
        """
        weights = self.inference_weights() if uses_onednn(points) else self.layer_weights()
        encoded = positional_encoding(points, self.xyz_freqs)
        h = encoded
        for i, (weight, bias) in enumerate(weights[:self.depth]):
            if i == self.skip + 1:
                h = torch.cat([encoded, h], dim=-1)
            h = dense(h, weight, bias, relu=True)
        head_weight, head_bias = weights[self.depth]
        if not self.use_viewdirs:
            return dense(h, head_weight, head_bias)[:, :4]
        folded = dense(h, head_weight, head_bias)  # (n, width/2 + 1)
        half = self.width // 2
        w_dirs = self.views_linears[0].weight[:, self.width:]
        hidden = F.relu(torch.addmm(folded[:, :half], positional_encoding(view_dirs, self.dir_freqs), w_dirs.T))
        return torch.cat([dense(hidden, self.rgb_linear.weight, self.rgb_linear.bias), folded[:, half:]], dim=-1)

    def layer_weights(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(weight (out, in), bias (out,)) of the ``depth`` point layers, then of the head.

        The head is ``output_linear``, or with view directions the folded product of ``feature_linear``
        into ``views_linears`` stacked with ``alpha_linear``: (width/2 + 1, width).
        """
        layers = [(layer.weight, layer.bias) for layer in self.pts_linears]
        if not self.use_viewdirs:
            return layers + [(self.output_linear.weight, self.output_linear.bias)]
        views = self.views_linears[0]
        w_feature = views.weight[:, :self.width]
        weight = torch.cat([w_feature @ self.feature_linear.weight, self.alpha_linear.weight])
        bias = torch.cat([w_feature @ self.feature_linear.bias + views.bias, self.alpha_linear.bias])
        return layers + [(weight, bias)]

    def inference_weights(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``layer_weights`` packed for oneDNN, cached until a parameter changes (version or storage).

        Parameters created under ``torch.inference_mode`` keep no version counter; for them only a
        new storage is seen.
        """
        key = tuple((p.data_ptr(), None if p.is_inference() else p._version) for p in self.parameters())
        if getattr(self, "_packed_key", None) != key:
            self._packed = [(pack_weight(w, self.chunk_points), b.detach()) for w, b in self.layer_weights()]
            self._packed_key = key
        return self._packed

    def __getstate__(self) -> dict:
        """Pickle and deepcopy without the packed-weight cache (oneDNN's opaque tensors have no storage)."""
        state = self.__dict__.copy()
        state.pop("_packed", None)
        state.pop("_packed_key", None)
        return state

    def forward(self, points: torch.Tensor, view_dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raw = self.raw(points, view_dirs)
        return torch.sigmoid(raw[:, :3]), F.relu(raw[:, 3])

    def config(self) -> dict:
        return {"depth": self.depth, "width": self.width, "skip": self.skip, "xyz_freqs": self.xyz_freqs,
                "dir_freqs": self.dir_freqs, "use_viewdirs": self.use_viewdirs, "output_ch": self.output_ch}


def check_state_dict(model: nn.Module, state: dict, source: str) -> None:
    """Raise ValueError listing every missing key, unexpected key and shape mismatch."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = sorted(f"{k}: checkpoint {tuple(state[k].shape)}, model {tuple(expected[k].shape)}"
                    for k in set(expected) & set(state) if tuple(state[k].shape) != tuple(expected[k].shape))
    if missing or unexpected or shapes:
        raise ValueError(f"checkpoint {source} does not fit NeRFMLP{model.config()}: missing keys {missing}; "
                         f"unexpected keys {unexpected}; wrong shapes {shapes}")


def load_nerf_pytorch(path: str | Path, network: str = "coarse", device: str | torch.device = "cpu",
                      **architecture) -> NeRFMLP:
    """A nerf-pytorch ``.tar`` checkpoint's coarse (default) or fine network, in eval mode on ``device``.

    Whether it uses view directions (and its ``output_linear`` width) is read from the state dict;
    other architecture arguments default to nerf-pytorch's and may be given.
    """
    if network not in NETWORK_KEYS:
        raise ValueError(f"network must be one of {sorted(NETWORK_KEYS)}, got {network!r}")
    checkpoint = torch.load(path, map_location=device, weights_only=True)
    key = NETWORK_KEYS[network]
    if not isinstance(checkpoint, dict) or key not in checkpoint:
        found = sorted(checkpoint) if isinstance(checkpoint, dict) else type(checkpoint).__name__
        raise ValueError(f"checkpoint {path} has no {key!r} ({network} network); it has {found}")
    state = checkpoint[key]
    architecture.setdefault("use_viewdirs", "output_linear.weight" not in state)
    if "output_linear.weight" in state:
        architecture.setdefault("output_ch", state["output_linear.weight"].shape[0])
    model = NeRFMLP(**architecture)
    check_state_dict(model, state, str(path))
    model.load_state_dict(state)
    return model.to(device).eval()
