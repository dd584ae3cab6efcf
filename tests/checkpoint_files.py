"""Checkpoint files to damage in tests: a tiny DDPG checkpoint, the real ones, and the raw
safetensors layout (8-byte header length, JSON header, tensor bytes) taken apart and put back."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from conftest import FakeEnv, dict_space
from latentwrap import WorldModel
from latentwrap.checkpoint.format import save_checkpoint
from latentwrap.policy import Actor, Critic

ROOT = Path(__file__).resolve().parents[1]
REAL = sorted((ROOT / "latentwrap" / "checkpoint" / "latents").glob("*.safetensors"))
"""The pretrained checkpoints shipped with the package (bf16, with actor and critic)."""
ENTRIES = (("velocity", (3,)), ("height", ()), ("orientations", (2, 2)))


def tiny_ddpg(path: Path, *, storage_dtype: str = "float32", pixels: bool = False) -> Path:
    """A small checkpoint as a DDPG run writes it: Dict observations, bounded actions, an actor
    and a twin critic in latentwrap's layout. Its weights are seeded, so each call is the same."""
    torch.manual_seed(0)
    if pixels:
        space: spaces.Space = spaces.Box(0, 255, (6, 16, 16), np.uint8)
        model = WorldModel((6, 16, 16), 2, latent_dim=4, hidden_dims=(8,))
    else:
        space = dict_space(ENTRIES)
        model = WorldModel((8,), 2, latent_dim=4, hidden_dims=(8, 6), inverse_dynamics=True)
    env = FakeEnv(space, spaces.Box(np.array([-2, 0], np.float32), np.array([2, 1], np.float32)))
    extra = {f"actor.{k}": v for k, v in Actor(4, 2, 8).state_dict().items()}
    extra.update({f"critic.{k}": v for k, v in Critic(4, 2, 8).state_dict().items()})
    return save_checkpoint(
        path, model, observation_space=env.observation_space, action_space=env.action_space,
        env_id="dm_control/walker-walk-v0", action_repeat=2, env_steps=100, eval_return=12.5,
        training={"seed": 1, "mode": "ddpg"}, tensors=extra, storage_dtype=storage_dtype,
        pixels={"size": 16, "frame_stack": 2, "camera_id": 0} if pixels else None,
    )


def split(data: bytes) -> tuple[dict[str, Any], bytes]:
    """``(header, tensor bytes)`` of a safetensors file's bytes; the config stays a string."""
    (n,) = struct.unpack("<Q", data[:8])
    return json.loads(data[8:8 + n]), data[8 + n:]


def join(header: dict[str, Any], body: bytes) -> bytes:
    """The bytes of a safetensors file with this header (padded to 8 bytes, as written)."""
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + body


def config_of(header: dict[str, Any]) -> dict[str, Any]:
    """The latentwrap config inside a header."""
    return json.loads(header["__metadata__"]["latentwrap"])


def with_config(data: bytes, config: Any, *, keep_digest: bool = False) -> bytes:
    """``data`` with its config replaced (and, unless ``keep_digest``, without a digest)."""
    header, body = split(data)
    if isinstance(config, dict) and not keep_digest:
        config = {k: v for k, v in config.items() if k != "sha256"}
    header["__metadata__"]["latentwrap"] = json.dumps(config)
    return join(header, body)


def edit_config(config: dict[str, Any], path: tuple, value: Any = ...) -> dict[str, Any]:
    """A copy of ``config`` with the entry at ``path`` set to ``value`` (deleted when omitted)."""
    config = json.loads(json.dumps(config))
    parent = config
    for key in path[:-1]:
        parent = parent[key]
    if value is ...:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return config


def latents(ckpt: Any) -> torch.Tensor:
    """The latents of a fixed batch of observations, for comparing two loads of one model."""
    obs = torch.linspace(-1.0, 1.0, 2 * int(np.prod(ckpt.model.obs_shape)))
    obs = obs.reshape(2, *ckpt.model.obs_shape)
    if ckpt.model.pixels:
        obs = ((obs + 1.0) * 127.0).to(torch.uint8)
    with torch.no_grad():
        return ckpt.model.encode(obs)
