"""NeRFMLP and its nerf-pytorch checkpoint loader, against an independent transcription of
nerf-pytorch's coarse pass (``perturb=0``, ``raw_noise_std=0``, ``N_importance=0``).

The reference below is written from nerf-pytorch's formulas (``Embedder``, ``NeRF``,
``get_rays``, ``ndc_rays``, ``render_rays``, ``raw2outputs``); it shares no code with the project.
"""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn
from torch.nn import functional as F

from nerfloc_core.fields import nerf_mlp
from nerfloc_core.fields.nerf_mlp import NeRFMLP, load_nerf_pytorch
from nerfloc_core.render.renderer import render_pixels
from nerfloc_core.scene import Camera

LEGO_CAMERA = Camera(height=200, width=200, focal=277.7777, near=2.0, far=6.0, white_background=True)
FERN_CAMERA = Camera(height=378, width=504, focal=407.5658, near=0.0, far=1.0, ndc=True)


# ---- reference: nerf-pytorch, transcribed ----------------------------------------------------

def ref_embed(x, multires):
    fns = [lambda v: v]
    for freq in 2.0 ** torch.linspace(0.0, multires - 1, steps=multires):
        for p_fn in (torch.sin, torch.cos):
            fns.append(lambda v, p_fn=p_fn, freq=freq: p_fn(v * freq))
    return torch.cat([fn(x) for fn in fns], -1)


class RefNeRF(nn.Module):
    def __init__(self, D=8, W=256, input_ch=63, input_ch_views=27, output_ch=4, skips=(4,), use_viewdirs=True):
        super().__init__()
        self.input_ch, self.input_ch_views, self.skips, self.use_viewdirs = input_ch, input_ch_views, skips, use_viewdirs
        self.pts_linears = nn.ModuleList(
            [nn.Linear(input_ch, W)] + [nn.Linear(W, W) if i not in skips else nn.Linear(W + input_ch, W)
                                        for i in range(D - 1)])
        self.views_linears = nn.ModuleList([nn.Linear(input_ch_views + W, W // 2)])
        if use_viewdirs:
            self.feature_linear = nn.Linear(W, W)
            self.alpha_linear = nn.Linear(W, 1)
            self.rgb_linear = nn.Linear(W // 2, 3)
        else:
            self.output_linear = nn.Linear(W, output_ch)

    def forward(self, x):
        input_pts, input_views = torch.split(x, [self.input_ch, self.input_ch_views], dim=-1)
        h = input_pts
        for i, _ in enumerate(self.pts_linears):
            h = F.relu(self.pts_linears[i](h))
            if i in self.skips:
                h = torch.cat([input_pts, h], -1)
        if not self.use_viewdirs:
            return self.output_linear(h)
        alpha = self.alpha_linear(h)
        h = torch.cat([self.feature_linear(h), input_views], -1)
        for i, _ in enumerate(self.views_linears):
            h = F.relu(self.views_linears[i](h))
        return torch.cat([self.rgb_linear(h), alpha], -1)


def ref_get_rays(H, W, focal, c2w):
    i, j = torch.meshgrid(torch.linspace(0, W - 1, W), torch.linspace(0, H - 1, H), indexing="ij")
    i, j = i.t(), j.t()
    dirs = torch.stack([(i - 0.5 * W) / focal, -(j - 0.5 * H) / focal, -torch.ones_like(i)], -1)
    rays_d = torch.sum(dirs[..., None, :] * c2w[:3, :3], -1)
    return c2w[:3, -1].expand(rays_d.shape), rays_d


def ref_ndc_rays(H, W, focal, near, rays_o, rays_d):
    t = -(near + rays_o[..., 2]) / rays_d[..., 2]
    rays_o = rays_o + t[..., None] * rays_d
    o0 = -1.0 / (W / (2.0 * focal)) * rays_o[..., 0] / rays_o[..., 2]
    o1 = -1.0 / (H / (2.0 * focal)) * rays_o[..., 1] / rays_o[..., 2]
    o2 = 1.0 + 2.0 * near / rays_o[..., 2]
    d0 = -1.0 / (W / (2.0 * focal)) * (rays_d[..., 0] / rays_d[..., 2] - rays_o[..., 0] / rays_o[..., 2])
    d1 = -1.0 / (H / (2.0 * focal)) * (rays_d[..., 1] / rays_d[..., 2] - rays_o[..., 1] / rays_o[..., 2])
    d2 = -2.0 * near / rays_o[..., 2]
    return torch.stack([o0, o1, o2], -1), torch.stack([d0, d1, d2], -1)


def ref_render(net, camera, c2w, n_samples, rows, cols, use_viewdirs=True):
    rays_o, rays_d = ref_get_rays(camera.height, camera.width, camera.focal, c2w)
    rays_o, rays_d = rays_o[rows, cols], rays_d[rows, cols]
    viewdirs = rays_d / torch.norm(rays_d, dim=-1, keepdim=True)
    if camera.ndc:
        rays_o, rays_d = ref_ndc_rays(camera.height, camera.width, camera.focal, 1.0, rays_o, rays_d)
    t_vals = torch.linspace(0.0, 1.0, steps=n_samples)
    z_vals = (camera.near * (1.0 - t_vals) + camera.far * t_vals).expand(rays_o.shape[0], n_samples)
    pts = rays_o[..., None, :] + rays_d[..., None, :] * z_vals[..., :, None]
    embedded = ref_embed(pts.reshape(-1, 3), 10)
    if use_viewdirs:
        embedded = torch.cat([embedded, ref_embed(viewdirs[:, None].expand(pts.shape).reshape(-1, 3), 4)], -1)
    raw = net(embedded).reshape(*pts.shape[:2], -1)
    dists = z_vals[..., 1:] - z_vals[..., :-1]
    dists = torch.cat([dists, torch.Tensor([1e10]).expand(dists[..., :1].shape)], -1)
    dists = dists * torch.norm(rays_d[..., None, :], dim=-1)
    rgb = torch.sigmoid(raw[..., :3])
    alpha = 1.0 - torch.exp(-F.relu(raw[..., 3]) * dists)
    weights = alpha * torch.cumprod(torch.cat([torch.ones((alpha.shape[0], 1)), 1.0 - alpha + 1e-10], -1), -1)[:, :-1]
    rgb_map = torch.sum(weights[..., None] * rgb, -2)
    if camera.white_background:
        rgb_map = rgb_map + (1.0 - torch.sum(weights, -1)[..., None])
    return rgb_map


# ---- fixtures -------------------------------------------------------------------------------

def random_nerf(seed, use_viewdirs=True, output_ch=4):
    """A reference network with random weights that give visible, varied density and colour."""
    torch.manual_seed(seed)
    net = RefNeRF(use_viewdirs=use_viewdirs, output_ch=output_ch, input_ch_views=27 if use_viewdirs else 0)
    with torch.no_grad():
        net.pts_linears[0].weight.mul_(3.0)  # sharper spatial variation
        if use_viewdirs:
            net.alpha_linear.weight.mul_(20.0)
            net.rgb_linear.weight.mul_(20.0)
        else:
            net.output_linear.weight.mul_(20.0)
    return net.eval()


def psnr(a, b):
    return -10.0 * math.log10(max(F.mse_loss(a, b).item(), 1e-20))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    coarse, fine = random_nerf(1), random_nerf(2)
    path = tmp_path_factory.mktemp("ckpt") / "lego_200000.tar"
    optimizer = torch.optim.Adam(list(coarse.parameters()) + list(fine.parameters()), lr=5e-4)
    torch.save({"global_step": 200000, "network_fn_state_dict": coarse.state_dict(),
                "network_fine_state_dict": fine.state_dict(), "optimizer_state_dict": optimizer.state_dict()}, path)
    return path, coarse, fine


def lego_pose():
    theta, phi, radius = math.radians(30.0), math.radians(-30.0), 4.0
    pose = torch.eye(4)
    pose[:3, 3] = torch.tensor([radius * math.cos(phi) * math.sin(theta), -radius * math.cos(phi) * math.cos(theta),
                                -radius * math.sin(phi)])
    back = pose[:3, 3] / pose[:3, 3].norm()
    right = torch.linalg.cross(torch.tensor([0.0, 0.0, 1.0]), back)
    right = right / right.norm()
    pose[:3, :3] = torch.stack([right, torch.linalg.cross(back, right), back], dim=1)
    return pose


def pixel_grid(camera, step):
    rows, cols = torch.meshgrid(torch.arange(0, camera.height, step), torch.arange(0, camera.width, step), indexing="ij")
    return rows.reshape(-1), cols.reshape(-1)


# ---- tests ----------------------------------------------------------------------------------

@pytest.mark.parametrize("network", ["coarse", "fine"])
def test_render_matches_nerf_pytorch_coarse_pass(checkpoint, network):
    path, coarse, fine = checkpoint
    field = load_nerf_pytorch(path, network=network)
    pose = lego_pose()
    rows, cols = pixel_grid(LEGO_CAMERA, 10)
    with torch.no_grad():
        expected = ref_render(coarse if network == "coarse" else fine, LEGO_CAMERA, pose, 32, rows, cols)
        other = ref_render(fine if network == "coarse" else coarse, LEGO_CAMERA, pose, 32, rows, cols)
        ours = render_pixels(field, LEGO_CAMERA, pose[None], torch.stack([rows, cols], -1), 32).rgb[0]
    assert expected.std() > 0.05  # the reference image has content
    assert psnr(other, expected) < 30  # a different network is told apart
    assert psnr(ours, expected) > 40


def test_ndc_render_matches_nerf_pytorch(checkpoint):
    path, coarse, _ = checkpoint
    field = load_nerf_pytorch(path)
    pose = torch.eye(4)
    pose[:3, 3] = torch.tensor([0.1, -0.05, 0.02])
    rows, cols = pixel_grid(FERN_CAMERA, 21)
    with torch.no_grad():
        expected = ref_render(coarse, FERN_CAMERA, pose, 24, rows, cols)
        ours = render_pixels(field, FERN_CAMERA, pose[None], torch.stack([rows, cols], -1), 24).rgb[0]
    assert expected.std() > 0.05
    assert psnr(ours, expected) > 40


def test_checkpoint_without_view_directions(tmp_path):
    net = random_nerf(3, use_viewdirs=False, output_ch=5)  # nerf-pytorch's output_ch with N_importance > 0
    torch.save({"network_fn_state_dict": net.state_dict(), "global_step": 1}, tmp_path / "noview.tar")
    field = load_nerf_pytorch(tmp_path / "noview.tar")
    assert not field.use_viewdirs and field.output_ch == 5
    rows, cols = pixel_grid(LEGO_CAMERA, 25)
    with torch.no_grad():
        expected = ref_render(net, LEGO_CAMERA, lego_pose(), 16, rows, cols, use_viewdirs=False)
        ours = render_pixels(field, LEGO_CAMERA, lego_pose()[None], torch.stack([rows, cols], -1), 16).rgb[0]
    assert psnr(ours, expected) > 40


def test_bad_checkpoints_list_their_problems(tmp_path, checkpoint):
    state = dict(checkpoint[1].state_dict())
    state.pop("rgb_linear.bias")
    state["extra_linear.weight"] = torch.zeros(3)
    state["alpha_linear.weight"] = torch.zeros(2, 256)
    torch.save({"network_fn_state_dict": state}, tmp_path / "bad.tar")
    with pytest.raises(ValueError) as error:
        load_nerf_pytorch(tmp_path / "bad.tar")
    message = str(error.value)
    assert "bad.tar" in message and "['rgb_linear.bias']" in message and "['extra_linear.weight']" in message
    assert "alpha_linear.weight: checkpoint (2, 256), model (1, 256)" in message
    with pytest.raises(ValueError, match="no 'network_fine_state_dict'"):
        load_nerf_pytorch(tmp_path / "bad.tar", network="fine")


def test_config_round_trip_and_forward_shapes(checkpoint):
    field = load_nerf_pytorch(checkpoint[0])
    rebuilt = NeRFMLP(**field.config())
    rebuilt.load_state_dict(field.state_dict())
    points, dirs = torch.randn(50, 3), F.normalize(torch.randn(50, 3), dim=-1)
    with torch.no_grad():
        (rgb, sigma), (rgb2, sigma2) = field(points, dirs), rebuilt(points, dirs)
    assert rgb.shape == (50, 3) and sigma.shape == (50,)
    assert torch.equal(rgb, rgb2) and torch.equal(sigma, sigma2)
    assert (rgb >= 0).all() and (rgb <= 1).all() and (sigma >= 0).all()


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs an NVIDIA GPU")
def test_cuda_render_matches_cpu(checkpoint):
    pose = lego_pose()
    rows, cols = pixel_grid(LEGO_CAMERA, 10)
    pixels = torch.stack([rows, cols], -1)
    with torch.no_grad():
        cpu = render_pixels(load_nerf_pytorch(checkpoint[0]), LEGO_CAMERA, pose[None], pixels, 32)
        gpu = render_pixels(load_nerf_pytorch(checkpoint[0], device="cuda"), LEGO_CAMERA, pose[None].cuda(),
                            pixels.cuda(), 32)
    assert gpu.rgb.is_cuda and gpu.points_queried == cpu.points_queried
    assert psnr(gpu.rgb.cpu(), cpu.rgb) > 40


def test_inference_path_equals_training_path_and_gradients_reach_every_layer(checkpoint):
    field = load_nerf_pytorch(checkpoint[0])
    points, dirs = torch.randn(64, 3), F.normalize(torch.randn(64, 3), dim=-1)
    rgb, sigma = field(points, dirs)  # autograd path (F.linear)
    with torch.no_grad():
        fused_rgb, fused_sigma = field(points, dirs)  # fused CPU inference path
    assert torch.allclose(rgb, fused_rgb, atol=1e-5) and torch.allclose(sigma, fused_sigma, atol=1e-4)
    (rgb.sum() + sigma.sum()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in field.parameters())


def test_packed_weights_follow_parameter_changes_and_survive_pickling(checkpoint):
    import copy
    import pickle

    field = load_nerf_pytorch(checkpoint[0])
    points, dirs = torch.randn(5000, 3), F.normalize(torch.randn(5000, 3), dim=-1)  # more than one chunk's rows
    with torch.inference_mode():
        packed_rgb, packed_sigma = field(points, dirs)
    reference_rgb, reference_sigma = field(points, dirs)  # autograd path: plain weights, F.linear
    assert torch.allclose(packed_rgb, reference_rgb, atol=1e-5)
    assert torch.allclose(packed_sigma, reference_sigma, atol=1e-4)
    clone = pickle.loads(pickle.dumps(field))  # the cache of opaque oneDNN tensors is left out
    with torch.inference_mode():
        assert torch.equal(clone(points, dirs)[0], packed_rgb)
        assert torch.equal(copy.deepcopy(field)(points, dirs)[0], packed_rgb)
    with torch.no_grad():
        field.pts_linears[0].weight.mul_(2.0)
    with torch.inference_mode():
        changed_rgb, _ = field(points, dirs)
    assert torch.allclose(changed_rgb, field(points, dirs)[0], atol=1e-5)
    assert not torch.allclose(changed_rgb, packed_rgb, atol=1e-3)


NO_BF16 = pytest.mark.skipif(not nerf_mlp.cpu_does_bf16(), reason="this CPU has no bf16 matrix products (detected)")


@NO_BF16
def test_auto_precision_takes_bf16_only_on_amx_and_only_where_it_renders_within_40_db(checkpoint, monkeypatch):
    smooth = NeRFMLP().eval()  # default initialisation: outputs of moderate size ...
    with torch.no_grad():
        smooth.alpha_linear.bias.fill_(3.0)  # ... and density well above 0, so bf16 turns none on or off
    amplified = load_nerf_pytorch(checkpoint[0])  # heads scaled 20x: bf16's rounding shows
    points = torch.rand(64, 3)
    with torch.no_grad():
        monkeypatch.setattr(nerf_mlp, "cpu_has_amx", lambda: False)
        assert smooth.inference_dtype(points) == torch.float32
        monkeypatch.setattr(nerf_mlp, "cpu_has_amx", lambda: True)
        assert smooth.bf16_psnr() >= 40 and smooth.inference_dtype(points) == torch.bfloat16
        assert amplified.bf16_psnr() < 40 and amplified.inference_dtype(points) == torch.float32
        assert smooth.inference_dtype(points.cuda() if torch.cuda.is_available() else points.to("meta")) == torch.float32
        smooth.precision = "fp32"
        assert smooth.inference_dtype(points) == torch.float32
    assert smooth.inference_dtype(points) == torch.float32  # grad on: always fp32


@NO_BF16
def test_bf16_renders_match_fp32_within_40_db():
    field = NeRFMLP().eval()
    pose = lego_pose()
    rows, cols = pixel_grid(LEGO_CAMERA, 8)
    pixels = torch.stack([rows, cols], -1)
    with torch.no_grad():
        field.precision = "fp32"
        fp32 = render_pixels(field, LEGO_CAMERA, pose[None], pixels, 32).rgb
        field.precision = "bf16"
        bf16 = render_pixels(field, LEGO_CAMERA, pose[None], pixels, 32).rgb
    assert psnr(bf16, fp32) >= 40 and not torch.equal(bf16, fp32)


def test_cpu_features_can_be_reported_absent(monkeypatch):
    monkeypatch.setenv(nerf_mlp.CPU_HIDE_ENV, "amx, AVX512")
    assert not any(f.startswith(("amx", "avx512")) for f in nerf_mlp.cpu_features())
    assert not nerf_mlp.cpu_has_amx()
    monkeypatch.delenv(nerf_mlp.CPU_HIDE_ENV)
    if "avx2" in nerf_mlp.listed_cpu_features():
        assert "avx2" in nerf_mlp.cpu_features()


def test_bf16_on_a_cpu_without_bf16_runs_in_fp32_with_a_warning(monkeypatch):
    monkeypatch.setenv(nerf_mlp.CPU_HIDE_ENV, "amx,avx512,avx_ne_convert")  # an AVX2-only CPU, as this code sees it
    assert not nerf_mlp.cpu_does_bf16()
    field = NeRFMLP().eval()
    pose = lego_pose()
    rows, cols = pixel_grid(LEGO_CAMERA, 8)
    pixels = torch.stack([rows, cols], -1)
    with torch.no_grad():
        field.precision = "fp32"
        fp32 = render_pixels(field, LEGO_CAMERA, pose[None], pixels, 8).rgb
        field.precision = "bf16"
        with pytest.warns(RuntimeWarning, match="precision bf16: this CPU has no bf16 matrix products.*running in fp32"):
            fallback = render_pixels(field, LEGO_CAMERA, pose[None], pixels, 8).rgb
        field.precision = "auto"
        monkeypatch.setattr(nerf_mlp, "cpu_has_amx", lambda: True)  # even where AMX were reported
        assert field.inference_dtype(pixels.float()) == torch.float32
    assert torch.equal(fallback, fp32)
