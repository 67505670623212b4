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

import functools
import os
import warnings
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from nerfloc_core.fields.base import Field

NETWORK_KEYS = {"coarse": "network_fn_state_dict", "fine": "network_fine_state_dict"}
FUSED_CPU = (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
             and hasattr(torch.ops.mkldnn, "_reorder_linear_weight"))


PRECISIONS = ("auto", "fp32", "bf16")
PACKED_ROWS = 4096  # rows a call the packed weights are laid out for, and the samples of a CPU render
# chunk (measured best on CPU with packed weights among 2k-16k, benchmarks/bench_renderer.py)


CPU_HIDE_ENV = "NERFLOC_CPU_HIDE"  # e.g. "amx,avx512": CPU features reported absent (to test other CPUs' paths)


@functools.cache
def listed_cpu_features(hidden: str = "") -> frozenset[str]:
    """The CPU's feature flags in ``/proc/cpuinfo`` (empty where there is none), less every flag
    that starts with one of the comma-separated prefixes ``hidden``."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return frozenset()
    flags = {flag for line in lines if line.startswith(("flags", "Features")) for flag in line.split(":", 1)[1].split()}
    prefixes = tuple(p.strip().lower() for p in hidden.split(",") if p.strip())
    return frozenset(flag for flag in flags if not (prefixes and flag.startswith(prefixes)))


def cpu_features() -> frozenset[str]:
    """This CPU's feature flags, less those ``$NERFLOC_CPU_HIDE`` reports absent (prefixes: ``amx``
    hides amx_bf16, amx_tile, ...; ``avx512`` every AVX-512 flag)."""
    return listed_cpu_features(os.environ.get(CPU_HIDE_ENV, ""))


def cpu_has_amx() -> bool:
    """Whether this CPU multiplies bf16 matrices on AMX tiles (detected at run time, never assumed)."""
    check = getattr(torch.cpu, "_is_amx_tile_supported", None)
    return "amx_bf16" in cpu_features() and (check is None or bool(check()))


@functools.cache
def onednn_packs_bf16() -> bool:
    """Whether oneDNN packs a bf16 weight here (it raises on CPUs without AVX-512 BW/VL/DQ or
    AVX-NE-CONVERT)."""
    try:
        pack_weight(torch.zeros(16, 16, dtype=torch.bfloat16), 16)
        return True
    except RuntimeError:
        return False


def cpu_does_bf16() -> bool:
    """Whether bf16 inference runs on this CPU: oneDNN's bf16 products need AVX-512 BW, VL and DQ
    or AVX-NE-CONVERT (the flags of :func:`cpu_features`, then a real bf16 weight packing)."""
    flags = cpu_features()
    listed = {"avx512bw", "avx512vl", "avx512dq"} <= flags or "avx_ne_convert" in flags
    return listed and (not FUSED_CPU or onednn_packs_bf16())


def uses_onednn(x: torch.Tensor) -> bool:
    """Whether ``dense`` runs oneDNN's fused linear for ``x``: fp32 or bf16 CPU inference."""
    return (FUSED_CPU and x.device.type == "cpu" and x.dtype in (torch.float32, torch.bfloat16)
            and not torch.is_grad_enabled())


def dense(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, relu: bool = False) -> torch.Tensor:
    """``x @ weight.T + bias`` (then ReLU): (n, in) -> (n, out); no bias when it is None.

    CPU inference uses oneDNN's linear with the bias and ReLU fused into the matrix product (no
    extra passes over the activations); ``weight`` may then be one packed by ``pack_weight``.
    Otherwise ``F.linear``.
    """
    if uses_onednn(x) and x.dtype == weight.dtype:  # (autocast can hand it a bf16 x with fp32 weights)
        return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "relu" if relu else "none", [], "")
    y = F.linear(x, weight, bias)
    return F.relu(y) if relu else y


def pack_weight(weight: torch.Tensor, rows: int) -> torch.Tensor:
    """``weight`` (out, in) reordered into oneDNN's blocked layout for products with about ``rows`` rows.

    Packing once, instead of letting every call reorder the plain weight, ran a 256-wide layer on
    4096 rows at 1.16-1.2x the speed of the plain one (one thread, a per-layer timing; the renderer
    gain is in BENCHMARKS.md, "NeRFMLP on CPU").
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
    precision = "auto"  # inference precision, one of PRECISIONS; see inference_dtype
    BF16_MIN_PSNR = 40.0  # dB of bf16 against fp32 (colour and alpha on probe points) for "auto" to take bf16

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
        dtype = self.inference_dtype(points)  # the encodings in fp32: sin(2^9 x) needs x's precision
        encoded = positional_encoding(points, self.xyz_freqs).to(dtype)
        weights = self.inference_weights(dtype) if uses_onednn(encoded) else self.layer_weights(dtype)
        h = encoded
        for i, (weight, bias) in enumerate(weights[:self.depth]):
            if i == self.skip + 1:
                h = torch.cat([encoded, h], dim=-1)
            h = dense(h, weight, bias, relu=True)
        head_weight, head_bias = weights[self.depth]
        if not self.use_viewdirs:
            return dense(h, head_weight, head_bias)[:, :4].float()
        folded = dense(h, head_weight, head_bias)  # (n, width/2 + 1)
        half = self.width // 2
        w_dirs, (w_rgb, b_rgb) = weights[self.depth + 1:]
        hidden = F.relu(torch.addmm(folded[:, :half], positional_encoding(view_dirs, self.dir_freqs).to(dtype), w_dirs.T))
        return torch.cat([dense(hidden, w_rgb, b_rgb), folded[:, half:]], dim=-1).float()

    def inference_dtype(self, x: torch.Tensor) -> torch.dtype:
        """The dtype of an inference pass over ``x``: fp32 whenever grad is on or ``precision`` is
        "fp32"; bf16 when it is "bf16" (fp32, with a warning, on a CPU without bf16 products:
        :func:`cpu_does_bf16`); for "auto", bf16 on a CPU with AMX (about 7x fp32's matrix
        throughput there) if this network's bf16 outputs pass :meth:`bf16_psnr`, else fp32."""
        if torch.is_grad_enabled() or self.precision == "fp32":
            return torch.float32
        if self.precision == "bf16":
            if x.device.type == "cpu" and not cpu_does_bf16():
                warnings.warn("precision bf16: this CPU has no bf16 matrix products (oneDNN needs AVX-512 BW, VL "
                              "and DQ, or AVX-NE-CONVERT); running in fp32", RuntimeWarning, stacklevel=2)
                return torch.float32
            return torch.bfloat16
        if x.device.type != "cpu" or not (cpu_has_amx() and cpu_does_bf16()):
            return torch.float32
        key = tuple((p.data_ptr(), None if p.is_inference() else p._version) for p in self.parameters())
        if getattr(self, "_auto_key", None) != key:
            self._auto_dtype = torch.bfloat16 if self.bf16_psnr() >= self.BF16_MIN_PSNR else torch.float32
            self._auto_key = key
        return self._auto_dtype

    @torch.no_grad()
    def bf16_psnr(self, n: int = 4096) -> float:
        """The lowest PSNR (dB) of this network's bf16 colours and alphas (over steps of 0.01, 0.1
        and 1) against its fp32 ones, at ``n`` fixed probe points in [-2, 2]^3 with random directions;
        0 if bf16 turns any probe's density on or off (the renderer's last sample, spacing 1e10,
        turns such a flip into a whole pixel's colour)."""
        generator = torch.Generator().manual_seed(0)
        device = next(self.parameters()).device
        points = (torch.rand(n, 3, generator=generator) * 4.0 - 2.0).to(device)
        dirs = F.normalize(torch.randn(n, 3, generator=generator), dim=-1).to(device)
        outputs = {}
        for precision in ("fp32", "bf16"):
            saved, self.precision = self.precision, precision
            try:
                rgb, sigma = self(points, dirs)
            finally:
                self.precision = saved
            alphas = [-torch.expm1(-step * sigma)[:, None] for step in (0.01, 0.1, 1.0)]
            outputs[precision] = torch.cat([rgb, *alphas, (sigma > 0).float()[:, None]], dim=-1)
        if not torch.equal(outputs["bf16"][:, -1], outputs["fp32"][:, -1]):
            return 0.0
        errors = (outputs["bf16"] - outputs["fp32"])[:, :-1].square().mean(dim=0).clamp(min=1e-20)
        return float(-10.0 * torch.log10(errors.max()))

    def layer_weights(self, dtype: torch.dtype = torch.float32) -> list:
        """:meth:`fp32_layer_weights` in ``dtype``."""
        if dtype == torch.float32:
            return self.fp32_layer_weights()
        return [tuple(t.to(dtype) for t in item) if isinstance(item, tuple) else item.to(dtype)
                for item in self.fp32_layer_weights()]

    def fp32_layer_weights(self) -> list:
        """(weight (out, in), bias (out,)) of the ``depth`` point layers, then of the head.

        The head is ``output_linear``, or with view directions the folded product of ``feature_linear``
        into ``views_linears`` stacked with ``alpha_linear``: (width/2 + 1, width); then the
        direction part of ``views_linears`` (width/2, dir channels) and ``(rgb_linear weight, bias)``.
        """
        layers = [(layer.weight, layer.bias) for layer in self.pts_linears]
        if not self.use_viewdirs:
            return layers + [(self.output_linear.weight, self.output_linear.bias)]
        views = self.views_linears[0]
        w_feature = views.weight[:, :self.width]
        weight = torch.cat([w_feature @ self.feature_linear.weight, self.alpha_linear.weight])
        bias = torch.cat([w_feature @ self.feature_linear.bias + views.bias, self.alpha_linear.bias])
        return layers + [(weight, bias), views.weight[:, self.width:], (self.rgb_linear.weight, self.rgb_linear.bias)]

    def inference_weights(self, dtype: torch.dtype = torch.float32) -> list:
        """``layer_weights(dtype)`` with the matrix layers packed for oneDNN, cached per dtype until
        a parameter changes (version or storage).

        Parameters created under ``torch.inference_mode`` keep no version counter; for them only a
        new storage is seen.
        """
        key = (dtype, tuple((p.data_ptr(), None if p.is_inference() else p._version) for p in self.parameters()))
        if getattr(self, "_packed_key", None) != key:
            weights = self.layer_weights(dtype)
            count = self.depth + 1
            self._packed = [(pack_weight(w, PACKED_ROWS), b.detach()) for w, b in weights[:count]]
            self._packed += [w.detach() if not isinstance(w, tuple) else tuple(t.detach() for t in w)
                             for w in weights[count:]]
            self._packed_key = key
        return self._packed

    def __getstate__(self) -> dict:
        """Pickle and deepcopy without the packed-weight cache (oneDNN's opaque tensors have no storage)."""
        state = self.__dict__.copy()
        for cached in ("_packed", "_packed_key", "_auto_key", "_auto_dtype"):
            state.pop(cached, None)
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
