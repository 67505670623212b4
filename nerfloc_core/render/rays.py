"""Camera rays for any set of (poses x pixels), in nerf-pytorch's conventions, and the projection
of world points back to pixels."""

from __future__ import annotations

from dataclasses import dataclass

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


def project_points(camera: Camera, pose: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The pixels world points fall in, seen from one pose: the inverse of :func:`pixel_rays`.

    In the camera frame ``p_c = R^T (p - t)`` (x right, y up, looking down -z), a point at depth
    ``z = -p_c.z`` is at column ``cx + focal * p_c.x / z`` and row ``cy - focal * p_c.y / z``,
    rounded to the nearest pixel. pose: (4, 4) camera-to-world; points: (n, 3). Returns pixels
    (n, 2) long (row, col), and seen (n,) bool: in front of the camera and inside the image (the
    pixel of a point not seen is (0, 0)).
    """
    local = (points - pose[:3, 3]) @ pose[:3, :3]
    depth = -local[:, 2]
    col = torch.round(camera.cx + camera.focal * local[:, 0] / depth)
    row = torch.round(camera.cy - camera.focal * local[:, 1] / depth)
    seen = (depth > 0) & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    pixels = torch.stack([row, col], dim=-1).where(seen[:, None], torch.zeros(()))
    return pixels.long(), seen


@dataclass
class Rays:
    """Rays in render space (world, or NDC for forward-facing cameras) and what they should show.

    origins, directions: (n, 3) as the renderer samples them (t in [near, far]); view_dirs: (n, 3)
    unit world directions; colours: (n, 3) target pixel colours (or None).
    """

    origins: torch.Tensor
    directions: torch.Tensor
    view_dirs: torch.Tensor
    colours: torch.Tensor | None = None

    def __getitem__(self, index) -> "Rays":
        return Rays(self.origins[index], self.directions[index], self.view_dirs[index],
                    None if self.colours is None else self.colours[index])

    def __len__(self) -> int:
        return self.origins.shape[0]


def camera_rays(camera: Camera, poses: torch.Tensor, images: torch.Tensor | None = None) -> Rays:
    """All pixels' rays of poses (P, 4, 4), in render space, P * H * W of them in row-major order
    per pose; colours from images (P, H, W, 3)."""
    origins, directions = pixel_rays(camera, poses, image_pixels(camera))
    origins, directions = origins.reshape(-1, 3), directions.reshape(-1, 3)
    origins, directions, view_dirs = render_space(camera, origins, directions)
    colours = None if images is None else images.reshape(-1, 3)
    return Rays(origins, directions, view_dirs, colours)
