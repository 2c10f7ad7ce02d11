"""Plugging GeoProp into a policy we did not write.

``TransformerPolicy`` below stands for "someone else's" policy: it has its own observation
encoder (a small CNN per image + an MLP on the joint state, one token each per frame) and a
transformer that reads those tokens with learned action queries and regresses an action chunk.
The only contract between the policy and its encoder is:

    obs_encoder(images (B, To, 3, H, W) normalised float, q (B, Th, J) joint states) -> tokens (B, N, D)

``GeoPropAdapter`` fits it with a three-line wrapper (``GeoPropTokens``): it takes the same
images and the joint-state history (Th = To + 3 frames, oldest first: the look-ahead fits a
quadratic to 4 EE positions per frame), runs FK and the camera projection inside, and returns
``EncoderOutput.tokens`` (B, To * (2A + 1), D) - per frame the grounded token, the look-ahead
token (per arm) and a global token. The policy is otherwise unchanged.

Both policies train for a few steps on a small synthetic dataset (smooth joint trajectories of
the Panda, images with a bright marker where the EE projects), printing shapes and losses.

    .venv/bin/python examples/outside_policy.py
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from geoprop_fk import Camera, RobotModel
from geoprop_fk.nn import EncoderSettings, GeoPropAdapter

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"
TO, TH, TA = 2, 5, 8  # observation frames, state frames (To + 3 for the look-ahead), action chunk
IMAGE_SIZE, D_MODEL = 96, 64
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)


# ---------------------------------------------------------------------------- someone else's policy
class OwnObsEncoder(nn.Module):
    """The outside policy's own encoder: a CNN token per image + an MLP token per joint state.

    forward(images (B, To, 3, H, W), q (B, Th, J)) -> tokens (B, 2 * To, D); reads q[:, -To:].
    """

    def __init__(self, num_joints: int, d_model: int = D_MODEL) -> None:
        super().__init__()
        self.cnn = nn.Sequential(
            nn.Conv2d(3, 32, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
            nn.Linear(64, d_model),
        )
        self.state_mlp = nn.Sequential(nn.Linear(num_joints, 128), nn.ReLU(), nn.Linear(128, d_model))

    def forward(self, images: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        B, To = images.shape[:2]
        image_tokens = self.cnn(images.flatten(0, 1)).view(B, To, -1)  # (B, To, D)
        state_tokens = self.state_mlp(q[:, -To:])  # (B, To, D)
        return torch.stack((image_tokens, state_tokens), 2).flatten(1, 2)  # (B, 2 * To, D)


class TransformerPolicy(nn.Module):
    """Observation tokens + Ta learned action queries -> transformer -> action chunk (B, Ta, J).

    Any ``obs_encoder(images, q) -> (B, N, D)`` works; N may differ between encoders.
    """

    def __init__(self, obs_encoder: nn.Module, action_dim: int, d_model: int = D_MODEL, max_tokens: int = 32) -> None:
        super().__init__()
        self.obs_encoder = obs_encoder
        self.position = nn.Parameter(torch.randn(max_tokens, d_model) * 0.02)
        self.action_queries = nn.Parameter(torch.randn(TA, d_model) * 0.02)
        layer = nn.TransformerEncoderLayer(d_model, nhead=4, dim_feedforward=128, dropout=0.0, batch_first=True)
        self.transformer = nn.TransformerEncoder(layer, num_layers=2)
        self.head = nn.Linear(d_model, action_dim)

    def forward(self, images: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        tokens = self.obs_encoder(images, q)  # (B, N, D)
        B, N, _ = tokens.shape
        queries = self.action_queries.expand(B, -1, -1)  # (B, Ta, D)
        x = torch.cat((tokens, queries), 1) + self.position[: N + TA]
        return self.head(self.transformer(x)[:, N:])  # (B, Ta, action_dim)


# ---------------------------------------------------------------------------- the swap
class GeoPropTokens(nn.Module):
    """GeoPropAdapter behind the outside policy's encoder contract: (images, q) -> tokens (B, N, D)."""

    def __init__(self, adapter: GeoPropAdapter) -> None:
        super().__init__()
        self.adapter = adapter

    def forward(self, images: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self.adapter(images, q).tokens  # (B, To * (2A + 1), D)


# ---------------------------------------------------------------------------- a tiny dataset
def synthetic_dataset(
    robot: RobotModel, camera: Camera, n: int, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Windows of smooth joint trajectories around the home pose.

    Returns:
        images (n, To, 3, H, W) normalised, a marker drawn where the EE projects;
        q (n, Th, J) joint-state history, oldest first;
        target (n, Ta, J) the next Ta joint states relative to the newest one, scaled to about [-1, 1].
    """
    gen = torch.Generator().manual_seed(seed)
    J = robot.num_joints
    t = torch.arange(TH + TA, dtype=torch.float32) * 0.1  # (Th + Ta,) seconds
    freq = 0.5 + torch.rand(n, 1, J, generator=gen)
    phase = 2 * math.pi * torch.rand(n, 1, J, generator=gen)
    traj = robot.home() + 0.15 * torch.sin(freq * t[None, :, None] + phase)  # (n, Th + Ta, J)
    q, future = traj[:, :TH], traj[:, TH:]
    target = (future - q[:, -1:]) / 0.1
    uv_px, _, visible = camera.project(robot.forward(q[:, -TO:]).position[..., 0, :])  # (n, To, 2), (n, To)
    images = 0.1 * torch.rand(n, TO, 3, IMAGE_SIZE, IMAGE_SIZE, generator=gen)
    rows = torch.arange(IMAGE_SIZE).view(IMAGE_SIZE, 1)
    cols = torch.arange(IMAGE_SIZE).view(1, IMAGE_SIZE)
    u, v = uv_px[..., 0, None, None], uv_px[..., 1, None, None]  # (n, To, 1, 1)
    marker = ((cols - u).abs() <= 3) & ((rows - v).abs() <= 3) & visible[..., None, None]
    images[:, :, 0] += marker.float()  # a red square on the EE
    return (images.clamp(0, 1) - MEAN) / STD, q, target


def train(name: str, policy: nn.Module, data: tuple[torch.Tensor, ...], steps: int, batch: int = 16) -> None:
    images, q, target = data
    optimiser = torch.optim.Adam(policy.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    params = sum(p.numel() for p in policy.parameters())
    with torch.no_grad():
        tokens = policy.obs_encoder(images[:batch], q[:batch])
        print(
            f"[{name}] images {tuple(images[:batch].shape)} + q {tuple(q[:batch].shape)} -> tokens {tuple(tokens.shape)}"
        )
        print(f"[{name}] action chunk {tuple(policy(images[:batch], q[:batch]).shape)}, {params / 1e6:.2f}M parameters")
    for step in range(steps):
        idx = torch.randint(0, images.shape[0], (batch,), generator=gen)
        loss = nn.functional.mse_loss(policy(images[idx], q[idx]), target[idx])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if step % 10 == 0 or step == steps - 1:
            print(f"[{name}] step {step:3d} loss {loss.item():.4f}")


def main(steps: int = 30) -> None:
    torch.manual_seed(0)
    torch.set_num_threads(min(2, torch.get_num_threads()))
    robot = RobotModel.from_spec("panda")
    camera = Camera.from_file(CALIB).for_policy_input(IMAGE_SIZE)  # 640x480 -> 96x96, K updated
    data = synthetic_dataset(robot, camera, n=64)

    own = TransformerPolicy(OwnObsEncoder(robot.num_joints), robot.num_joints)
    train("own encoder", own, data, steps)

    adapter = GeoPropAdapter(
        robot, camera, settings=EncoderSettings(backbone_width=16, backbone_norm="group", d_model=D_MODEL)
    )
    geoprop = TransformerPolicy(GeoPropTokens(adapter), robot.num_joints)  # the only line that changes
    train("GeoPropAdapter", geoprop, data, steps)


if __name__ == "__main__":
    main()
