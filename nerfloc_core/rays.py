"""Camera rays for any set of (poses x pixels), in nerf-pytorch's conventions."""

from __future__ import annotations

import torch

from nerfloc_core.scene import Camera


def pixel_rays(camera: Camera, poses: torch.Tensor, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays through ``pixels`` seen from every pose.

    poses: (n_poses, 4, 4) camera-to-world. pixels: (n_pixels, 2) integer (row, col).
    Returns origins, directions: (n_poses, n_pixels, 3) each; directions are not normalised
    (their camera-frame z component is -1), as in nerf-pytorch's ``get_rays``.
    """
    pixels = pixels.to(poses.device)
    rows = pixels[:, 0].to(poses.dtype)
    cols = pixels[:, 1].to(poses.dtype)
    camera_dirs = torch.stack(
        [(cols - camera.cx) / camera.focal, -(rows - camera.cy) / camera.focal, -torch.ones_like(rows)], dim=-1
    )  # (n_pixels, 3)
    rotations = poses[:, :3, :3]  # (n_poses, 3, 3)
    directions = torch.einsum("kj,pij->pki", camera_dirs, rotations)
    origins = poses[:, None, :3, 3].expand_as(directions)
    return origins, directions


def ndc_rays(camera: Camera, origins: torch.Tensor, directions: torch.Tensor, near_plane: float = 1.0):
    """Map rays to normalised device coordinates (nerf-pytorch's ``ndc_rays``).

    origins, directions: (..., 3). Returns the NDC origins and directions, (..., 3) each.
    """
    t = -(near_plane + origins[..., 2]) / directions[..., 2]
    origins = origins + t[..., None] * directions
    fx = -1.0 / (camera.width / (2.0 * camera.focal))
    fy = -1.0 / (camera.height / (2.0 * camera.focal))
    ox, oy, oz = origins.unbind(-1)
    dx, dy, dz = directions.unbind(-1)
    o = torch.stack([fx * ox / oz, fy * oy / oz, 1.0 + 2.0 * near_plane / oz], dim=-1)
    d = torch.stack([fx * (dx / dz - ox / oz), fy * (dy / dz - oy / oz), -2.0 * near_plane / oz], dim=-1)
    return o, d


def render_space(camera: Camera, origins: torch.Tensor, directions: torch.Tensor):
    """World rays (..., 3) as the renderer samples them: (origins, directions, view_dirs).

    View directions are the normalised world directions; forward-facing cameras then map the rays
    to NDC (nerf-pytorch's order), where depths run from the camera's near to far.
    """
    view_dirs = directions / directions.norm(dim=-1, keepdim=True)
    if camera.ndc:
        origins, directions = ndc_rays(camera, origins, directions)
    return origins, directions, view_dirs


def image_pixels(camera: Camera, device=None) -> torch.Tensor:
    """Every pixel of the image in row-major order: (height * width, 2) long (row, col)."""
    rows, cols = torch.meshgrid(
        torch.arange(camera.height, device=device), torch.arange(camera.width, device=device), indexing="ij"
    )
    return torch.stack([rows.reshape(-1), cols.reshape(-1)], dim=-1)
