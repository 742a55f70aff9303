#!/usr/bin/python3
"""Export LaST0's frozen latent-target encoders to TorchScript (torch.jit.trace, torch 1.13).

LaST0's latent chain-of-thought targets come from two frozen encoders:

  visual     Janus-Pro-1B's understanding encoder: a timm-style SigLIP ViT-L/16 at 384 px
             (janus/models/siglip_vit.py, siglip_large_patch16_384, select_layer=-1,
             class_token=False, ignore_head=True) followed by Janus' MlpProjector aligner
             (projector_type "mlp_gelu", depth 2).
  geometric  Uni3D-B's point-cloud encoder (baaivision/Uni3D models/point_encoder.py): a
             PointNet-style group encoder, then timm's eva02_base_patch14_448 blocks called
             without rotary embedding.

Every module class below mirrors the parameter names of timm / Janus / Uni3D, so the released
state dicts map onto them by name (see map_janus_state_dict / map_uni3d_state_dict).

TorchScript contract (all tensors float32, contiguous, on the module's device):

  visual     forward(pixels: [B, 3, S, S]) -> [B, T, D]
             pixels already preprocessed (Janus VLMImageProcessor: resize + pad to S, x/255,
             (x - 0.5) / 0.5).  S = 384, T = 576 (24 x 24 patches of 16 px).
             variant siglip_aligner: D = aligner width (2048 real); siglip: D = ViT width (1024);
             siglip_map: T = 1, D = ViT width (timm's MAP head, AttentionPoolLatent).
  geometric  forward(features: [B, G, K, C], centers: [B, G, 3]) -> [B, G, E]
             the cloud already grouped by the caller (FPS centres + kNN, see group_cloud):
             features[b, g, k] = (p_nbr - centre) (+ rgb / 255 when C = 6), centers[b, g] = centre.
             C = 3 (xyz, Uni3D's first conv sliced to its first 3 input channels, LaST0's default)
             or 6 (xyz + rgb).  E = 1024 real.  Variant cls: [B, 1, E] (Uni3D's global embedding).
             G and K are free (Uni3D-B uses G = 512, K = 64).

Tokens are never pooled inside the modules; pooling is the caller's business.

Modes:

  --janus DIR / --uni3d FILE   real checkpoints (needs the checkpoint files; UNTESTED in the
                               lastcot development environment, which has neither the
                               checkpoints nor internet).
  --tiny-random --out DIR      small random-weight models of the same architectures plus
                               PyTorch reference outputs on committed real inputs: the test
                               fixtures in tests/data/encoders (regenerate with
                               /usr/bin/python3 tools/export_encoders.py --tiny-random
                               --out tests/data/encoders).
  --full-size-random --out DIR full-size architectures with random weights, for benchmarks only.

Each exported file's sha256 is printed and written to DIR/encoders.json.

This file is importable (tools/bench/bench_encode_eager.py rebuilds the eager modules from it);
everything that runs is under main().
"""

import argparse
import hashlib
import io
import json
import math
import os
import re
import sys
import time
import zipfile
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn as nn

# ----------------------------------------------------------------------------------------------
# Architectures
# ----------------------------------------------------------------------------------------------

LN_EPS = 1e-6  # timm ViT (Janus: partial(nn.LayerNorm, eps=1e-6)) and timm Eva (timm LayerNorm)


class PatchEmbed(nn.Module):
    """timm PatchEmbed: Conv2d(k = stride = patch), flatten to [B, N, W]; norm is Identity."""

    def __init__(self, img_size: int, patch_size: int, in_chans: int, embed_dim: int):
        super().__init__()
        self.img_size = img_size
        self.patch_size = patch_size
        self.grid_size = img_size // patch_size
        self.num_patches = self.grid_size * self.grid_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size,
                              bias=True)

    def forward(self, x):
        return self.proj(x).flatten(2).transpose(1, 2)


class Mlp(nn.Module):
    """timm Mlp: fc1 -> GELU (exact erf) -> fc2 (drop/norm are Identity in eval)."""

    def __init__(self, in_features: int, hidden_features: int):
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden_features)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_features, in_features)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class Attention(nn.Module):
    """Janus siglip_vit.Attention (timm ViT): fused qkv, q_norm/k_norm Identity, no dropout."""

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool = True):
        super().__init__()
        assert dim % num_heads == 0
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.scale = self.head_dim ** -0.5
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k, v = qkv.unbind(0)
        # The non-fused branch of timm/Janus (F.scaled_dot_product_attention does not exist in
        # torch 1.13); mathematically identical to the fused kernel.
        q = q * self.scale
        attn = (q @ k.transpose(-2, -1)).softmax(dim=-1)
        x = (attn @ v).transpose(1, 2).reshape(B, N, C)
        return self.proj(x)


class Block(nn.Module):
    """timm/Janus ViT Block, pre-norm; ls1/ls2 and drop_path Identity (no layer scale)."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, qkv_bias: bool = True,
                 eps: float = LN_EPS):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = Attention(dim, num_heads, qkv_bias=qkv_bias)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        x = x + self.mlp(self.norm2(x))
        return x


class AttentionPoolLatent(nn.Module):
    """timm AttentionPoolLatent (the SigLIP MAP head), latent_len 1, pool_type 'token'."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, qkv_bias: bool = True,
                 eps: float = LN_EPS):
        super().__init__()
        assert dim % num_heads == 0
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.scale = self.head_dim ** -0.5
        self.latent_len = 1
        self.latent = nn.Parameter(torch.zeros(1, 1, dim))
        self.q = nn.Linear(dim, dim, bias=qkv_bias)
        self.kv = nn.Linear(dim, dim * 2, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x):
        B, N, C = x.shape
        q_latent = self.latent.expand(B, -1, -1)
        q = self.q(q_latent).reshape(B, self.latent_len, self.num_heads, self.head_dim)
        q = q.transpose(1, 2)
        kv = self.kv(x).reshape(B, N, 2, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        k, v = kv.unbind(0)
        q = q * self.scale
        attn = (q @ k.transpose(-2, -1)).softmax(dim=-1)
        x = (attn @ v).transpose(1, 2).reshape(B, self.latent_len, C)
        x = self.proj(x)
        x = x + self.mlp(self.norm(x))
        return x  # [B, 1, C]; timm then takes x[:, 0], we keep the token axis


class VisionTransformer(nn.Module):
    """Janus' timm-style VisionTransformer with class_token=False, no_embed_class=False,
    pre_norm=False (norm_pre Identity), global_pool='map' (fc_norm Identity, `norm` LayerNorm).
    `attn_pool` exists only when with_map_head (the export variants that need it)."""

    def __init__(self, img_size: int, patch_size: int, width: int, depth: int, heads: int,
                 mlp_ratio: float, qkv_bias: bool = True, eps: float = LN_EPS,
                 with_final_norm: bool = True, with_map_head: bool = False):
        super().__init__()
        self.patch_embed = PatchEmbed(img_size, patch_size, 3, width)
        self.pos_embed = nn.Parameter(torch.zeros(1, self.patch_embed.num_patches, width))
        self.blocks = nn.Sequential(*[Block(width, heads, mlp_ratio, qkv_bias, eps)
                                      for _ in range(depth)])
        self.norm = nn.LayerNorm(width, eps=eps) if with_final_norm else None
        self.attn_pool = (AttentionPoolLatent(width, heads, mlp_ratio, qkv_bias, eps)
                          if with_map_head else None)

    def forward_features(self, x):
        x = self.patch_embed(x)
        x = x + self.pos_embed
        x = self.blocks(x)
        if self.norm is not None:
            x = self.norm(x)
        return x


class MlpProjector(nn.Module):
    """Janus MlpProjector, projector_type 'mlp_gelu': Linear, (GELU, Linear) x (depth - 1)."""

    def __init__(self, input_dim: int, n_embed: int, depth: int = 2):
        super().__init__()
        mods: List[nn.Module] = [nn.Linear(input_dim, n_embed)]
        for _ in range(1, depth):
            mods.append(nn.GELU())
            mods.append(nn.Linear(n_embed, n_embed))
        self.layers = nn.Sequential(*mods)

    def forward(self, x):
        return self.layers(x)


class JanusVisionEncoder(nn.Module):
    """forward(pixels [B,3,S,S] float32) -> [B, T, D] float32.

    State-dict keys: vision_tower.<timm ViT names>, aligner.layers.<i>.* (Janus'
    vision_model.vision_tower.* and aligner.layers.* with the `vision_model.` prefix dropped)."""

    def __init__(self, config: Dict):
        super().__init__()
        c = config
        self.config = dict(c)
        self.output = c["output"]
        if self.output not in ("tokens", "map"):
            raise ValueError("visual output must be 'tokens' or 'map', got %r" % self.output)
        self.vision_tower = VisionTransformer(
            c["image_size"], c["patch_size"], c["width"], c["depth"], c["heads"],
            c["mlp_ratio"], c.get("qkv_bias", True), c.get("ln_eps", LN_EPS),
            with_final_norm=c.get("final_norm", True), with_map_head=self.output == "map")
        al = c.get("aligner")
        if al is not None and self.output == "map":
            raise ValueError("the MAP head output is not fed to the aligner in Janus")
        self.aligner = (MlpProjector(c["width"], al["n_embed"], al.get("depth", 2))
                        if al is not None else None)

    def forward(self, pixels):
        x = self.vision_tower.forward_features(pixels)
        if self.output == "map":
            x = self.vision_tower.attn_pool(x)
        if self.aligner is not None:
            x = self.aligner(x)
        return x


class Uni3DGroupEncoder(nn.Module):
    """Uni3D models/point_encoder.py Encoder, with the input channel count a parameter."""

    def __init__(self, in_channels: int, encoder_channel: int, first: Tuple[int, int] = (128, 256),
                 second_hidden: int = 512, bn_eps: float = 1e-5):
        super().__init__()
        self.in_channels = in_channels
        self.encoder_channel = encoder_channel
        self.first_conv = nn.Sequential(
            nn.Conv1d(in_channels, first[0], 1),
            nn.BatchNorm1d(first[0], eps=bn_eps),
            nn.ReLU(inplace=True),
            nn.Conv1d(first[0], first[1], 1))
        self.second_conv = nn.Sequential(
            nn.Conv1d(2 * first[1], second_hidden, 1),
            nn.BatchNorm1d(second_hidden, eps=bn_eps),
            nn.ReLU(inplace=True),
            nn.Conv1d(second_hidden, encoder_channel, 1))

    def forward(self, point_groups):
        bs, g, n, c = point_groups.shape
        x = point_groups.reshape(bs * g, n, c).transpose(2, 1)
        feature = self.first_conv(x)                                    # BG h n
        feature_global = torch.max(feature, dim=2, keepdim=True)[0]     # BG h 1
        feature = torch.cat([feature_global.expand(-1, -1, n), feature], dim=1)
        feature = self.second_conv(feature)                             # BG enc n
        feature_global = torch.max(feature, dim=2, keepdim=False)[0]    # BG enc
        return feature_global.reshape(bs, g, self.encoder_channel)


class EvaAttention(nn.Module):
    """timm EvaAttention with qkv_fused=False (eva02_base_patch14_448): q_proj (bias=qkv_bias),
    k_proj (no bias), v_proj (bias=qkv_bias); norm Identity (scale_attn_inner=False); no rope
    (Uni3D calls blk(x))."""

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool = True):
        super().__init__()
        assert dim % num_heads == 0
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.scale = self.head_dim ** -0.5
        self.q_proj = nn.Linear(dim, dim, bias=qkv_bias)
        self.k_proj = nn.Linear(dim, dim, bias=False)
        self.v_proj = nn.Linear(dim, dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        B, N, C = x.shape
        q = self.q_proj(x).reshape(B, N, self.num_heads, self.head_dim).transpose(1, 2)
        k = self.k_proj(x).reshape(B, N, self.num_heads, self.head_dim).transpose(1, 2)
        v = self.v_proj(x).reshape(B, N, self.num_heads, self.head_dim).transpose(1, 2)
        q = q * self.scale
        attn = (q @ k.transpose(-2, -1)).softmax(dim=-1)
        x = (attn @ v).transpose(1, 2).reshape(B, N, C)
        return self.proj(x)


class SwiGLU(nn.Module):
    """timm SwiGLU (separate fc1_g / fc1_x, used by Eva when scale_mlp=True), norm LayerNorm."""

    def __init__(self, in_features: int, hidden_features: int, eps: float = LN_EPS):
        super().__init__()
        self.fc1_g = nn.Linear(in_features, hidden_features)
        self.fc1_x = nn.Linear(in_features, hidden_features)
        self.act = nn.SiLU()
        self.norm = nn.LayerNorm(hidden_features, eps=eps)
        self.fc2 = nn.Linear(hidden_features, in_features)

    def forward(self, x):
        x_gate = self.fc1_g(x)
        x = self.fc1_x(x)
        x = self.act(x_gate) * x
        x = self.norm(x)
        return self.fc2(x)


class EvaBlock(nn.Module):
    """timm EvaBlock for eva02_base_patch14_448: init_values None (no gamma), pre-norm."""

    def __init__(self, dim: int, num_heads: int, mlp_hidden: int, qkv_bias: bool = True,
                 eps: float = LN_EPS):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = EvaAttention(dim, num_heads, qkv_bias)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = SwiGLU(dim, mlp_hidden, eps)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        x = x + self.mlp(self.norm2(x))
        return x


class EvaTrunk(nn.Module):
    """The parts of timm's Eva that Uni3D uses: blocks and fc_norm (global_pool='avg' makes
    `norm` Identity and `fc_norm` a LayerNorm); pos_drop is Identity in eval."""

    def __init__(self, dim: int, depth: int, num_heads: int, mlp_hidden: int,
                 qkv_bias: bool = True, eps: float = LN_EPS):
        super().__init__()
        self.blocks = nn.ModuleList([EvaBlock(dim, num_heads, mlp_hidden, qkv_bias, eps)
                                     for _ in range(depth)])
        self.fc_norm = nn.LayerNorm(dim, eps=eps)


class Uni3DPointEncoder(nn.Module):
    """Uni3D PointcloudEncoder without its Group (the caller groups):
    forward(features [B,G,K,C], centers [B,G,3]) -> [B, G, E] (output 'groups') or [B, 1, E]
    (output 'cls').  State-dict keys are Uni3D's point_encoder.* keys without the prefix."""

    def __init__(self, config: Dict):
        super().__init__()
        c = config
        self.config = dict(c)
        self.output = c["output"]
        if self.output not in ("groups", "cls"):
            raise ValueError("geometric output must be 'groups' or 'cls', got %r" % self.output)
        self.in_channels = c["in_channels"]
        if self.in_channels not in (3, 6):
            raise ValueError("in_channels must be 3 (xyz) or 6 (xyz+rgb)")
        self.encoder = Uni3DGroupEncoder(c["in_channels"], c["encoder_dim"],
                                         tuple(c["first_conv"]), c["second_conv_hidden"],
                                         c.get("bn_eps", 1e-5))
        self.encoder2trans = nn.Linear(c["encoder_dim"], c["trans_dim"])
        self.trans2embed = nn.Linear(c["trans_dim"], c["embed_dim"])
        self.cls_token = nn.Parameter(torch.zeros(1, 1, c["trans_dim"]))
        self.cls_pos = nn.Parameter(torch.zeros(1, 1, c["trans_dim"]))
        self.pos_embed = nn.Sequential(
            nn.Linear(3, c.get("pos_hidden", 128)),
            nn.GELU(),
            nn.Linear(c.get("pos_hidden", 128), c["trans_dim"]))
        self.visual = EvaTrunk(c["trans_dim"], c["depth"], c["heads"], c["mlp_hidden"],
                               c.get("qkv_bias", True), c.get("ln_eps", LN_EPS))

    def forward(self, features, centers):
        tokens = self.encoder2trans(self.encoder(features))            # B G trans
        B = tokens.shape[0]
        cls_tokens = self.cls_token.expand(B, -1, -1)
        cls_pos = self.cls_pos.expand(B, -1, -1)
        pos = self.pos_embed(centers)
        x = torch.cat((cls_tokens, tokens), dim=1)
        pos = torch.cat((cls_pos, pos), dim=1)
        x = x + pos
        for blk in self.visual.blocks:
            x = blk(x)
        if self.output == "cls":
            x = x[:, :1]        # Uni3D: visual.norm (Identity) then fc_norm on x[:, 0]
        else:
            x = x[:, 1:]        # LaST0: the group tokens, CLS dropped, same fc_norm
        x = self.visual.fc_norm(x)
        return self.trans2embed(x)


def dtype_from_name(name: str) -> torch.dtype:
    try:
        return {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}[name]
    except KeyError:
        raise ValueError("dtype must be fp32, fp16 or bf16, got %r" % name)


def build_module(kind: str, config: Dict) -> nn.Module:
    """Rebuilds the eager module of an exported file from its encoders.json config."""
    if kind in ("visual", "siglip_vit+janus_aligner"):
        return JanusVisionEncoder(config)
    if kind in ("geometric", "uni3d_pointcloud_encoder"):
        return Uni3DPointEncoder(config)
    raise ValueError("unknown encoder kind %r" % kind)


# ----------------------------------------------------------------------------------------------
# Configurations
# ----------------------------------------------------------------------------------------------

ARCH_VISUAL = "siglip_vit+janus_aligner"
ARCH_GEOMETRIC = "uni3d_pointcloud_encoder"

# Janus-Pro-1B: vision_config siglip_large_patch16_384 (width 1024, 24 layers, 16 heads, mlp 4,
# 384 px, patch 16); aligner_config mlp_gelu, depth 2, input_dim 1024, n_embed 2048.
JANUS_PRO_1B_VISUAL = dict(image_size=384, patch_size=16, width=1024, depth=24, heads=16,
                           mlp_ratio=4.0, qkv_bias=True, ln_eps=LN_EPS,
                           aligner=dict(type="mlp_gelu", depth=2, n_embed=2048))
# Same module types, fewer/narrower layers; identical 384 px / 16 px token grid (576 tokens).
TINY_VISUAL = dict(image_size=384, patch_size=16, width=64, depth=2, heads=4, mlp_ratio=4.0,
                   qkv_bias=True, ln_eps=LN_EPS, aligner=dict(type="mlp_gelu", depth=2, n_embed=128))

# Uni3D-B: pc_model eva02_base_patch14_448 (768 wide, 12 blocks, 12 heads, mlp_ratio 4*2/3,
# swiglu + scale_mlp), pc_feat_dim 768, pc_encoder_dim 512, embed_dim 1024.
UNI3D_B = dict(first_conv=[128, 256], second_conv_hidden=512, encoder_dim=512, trans_dim=768,
               depth=12, heads=12, mlp_hidden=int(768 * 4 * 2 / 3), embed_dim=1024,
               pos_hidden=128, qkv_bias=True, ln_eps=LN_EPS, bn_eps=1e-5)
TINY_UNI3D = dict(first_conv=[32, 64], second_conv_hidden=128, encoder_dim=64, trans_dim=64,
                  depth=2, heads=4, mlp_hidden=int(64 * 4 * 2 / 3), embed_dim=96,
                  pos_hidden=128, qkv_bias=True, ln_eps=LN_EPS, bn_eps=1e-5)

VISUAL_VARIANTS = ("siglip_aligner", "siglip", "siglip_map")

# Uni3D-B's grouping (scripts: --num-group 512 --group-size 64).
NUM_GROUP = 512
GROUP_SIZE = 64


def janus_select_layer_depth(total_depth: int, select_layer: int) -> int:
    """Janus create_siglip_vit: how many blocks a select_layer keeps."""
    if select_layer <= 0:
        depth = min(total_depth, total_depth + select_layer + 1)
    else:
        depth = min(total_depth, select_layer)
    if depth <= 0:
        raise ValueError("select_layer %d leaves no block of %d" % (select_layer, total_depth))
    return depth


def visual_config(base: Dict, variant: str, select_layer: int = -1, final_norm: bool = True,
                  dtype: str = "fp32") -> Dict:
    if variant not in VISUAL_VARIANTS:
        raise ValueError("visual variant must be one of %s" % (VISUAL_VARIANTS,))
    c = {k: v for k, v in base.items() if k != "aligner"}
    c["depth_total"] = base["depth"]
    c["select_layer"] = select_layer
    c["depth"] = janus_select_layer_depth(base["depth"], select_layer)
    c["final_norm"] = final_norm
    c["output"] = "map" if variant == "siglip_map" else "tokens"
    c["aligner"] = dict(base["aligner"]) if variant == "siglip_aligner" else None
    if variant == "siglip_map" and not final_norm:
        raise ValueError("siglip_map needs the final norm (timm applies the head after it)")
    c["dtype"] = dtype
    return c


def geometric_config(base: Dict, rgb: bool, cls: bool, dtype: str = "fp32") -> Dict:
    c = dict(base)
    c["in_channels"] = 6 if rgb else 3
    c["output"] = "cls" if cls else "groups"
    c["dtype"] = dtype
    return c


def visual_io(config: Dict) -> Tuple[List[Dict], List[Dict]]:
    s = config["image_size"]
    t = (s // config["patch_size"]) ** 2
    d = config["aligner"]["n_embed"] if config.get("aligner") else config["width"]
    if config["output"] == "map":
        t = 1
    return ([dict(name="pixels", shape=["B", 3, s, s], dtype="float32")],
            [dict(name="tokens", shape=["B", t, d], dtype="float32")])


def geometric_io(config: Dict) -> Tuple[List[Dict], List[Dict]]:
    t = 1 if config["output"] == "cls" else "G"
    return ([dict(name="features", shape=["B", "G", "K", config["in_channels"]], dtype="float32"),
             dict(name="centers", shape=["B", "G", 3], dtype="float32")],
            [dict(name="tokens", shape=["B", t, config["embed_dim"]], dtype="float32")])


# ----------------------------------------------------------------------------------------------
# Random initialisation (fixtures and benchmarks)
# ----------------------------------------------------------------------------------------------

def randomize_(module: nn.Module, seed: int = 0, first_conv_std: Optional[float] = None) -> None:
    """Deterministic non-trivial random weights.

    Values come from numpy's legacy RandomState(seed).random_sample (MT19937 + integer -> double
    arithmetic, bit-identical on every platform and numpy version), mapped to uniform
    distributions, in named_parameters / named_buffers order.  torch's own RNG is not used for
    weights because its normal sampler has CPU-specific vectorised paths.
      Linear / Conv weights  U(+-sqrt(3 / fan_in))  (std 1/sqrt(fan_in))
      biases                 U(+-0.1)
      LayerNorm / BatchNorm  weight 1 + U(+-0.3), bias U(+-0.2)
      BatchNorm running_mean U(+-0.2), running_var 1 + U(+-0.5)  (eval mode uses them)
      pos_embed              U(+-0.5 * sqrt(3)) (std 0.5); other free tensors (latent,
                             cls_token, cls_pos) std 1
    first_conv_std overrides the std of the geometric encoder's first Conv1d weight so
    centimetre-scale neighbour offsets move the output."""
    rng = np.random.RandomState(seed)

    def uni(shape, a):
        v = (rng.random_sample(tuple(shape)) * 2.0 - 1.0) * a
        return torch.from_numpy(v.astype(np.float32))

    modules = dict(module.named_modules())
    with torch.no_grad():
        for name, p in module.named_parameters():
            owner_name, _, leaf = name.rpartition(".")
            owner = modules[owner_name]
            if isinstance(owner, (nn.LayerNorm, nn.BatchNorm1d)):
                p.copy_(1.0 + uni(p.shape, 0.3) if leaf == "weight" else uni(p.shape, 0.2))
            elif leaf == "weight" and p.dim() >= 2:
                fan_in = p[0].numel()
                std = 1.0 / math.sqrt(fan_in)
                if first_conv_std is not None and name.endswith("encoder.first_conv.0.weight"):
                    std = first_conv_std
                p.copy_(uni(p.shape, math.sqrt(3.0) * std))
            elif leaf == "bias":
                p.copy_(uni(p.shape, 0.1))
            else:
                std = 0.5 if leaf == "pos_embed" else 1.0
                p.copy_(uni(p.shape, math.sqrt(3.0) * std))
        for name, b in module.named_buffers():
            leaf = name.rpartition(".")[2]
            if leaf == "running_mean":
                b.copy_(uni(b.shape, 0.2))
            elif leaf == "running_var":
                b.copy_(1.0 + uni(b.shape, 0.5))


# ----------------------------------------------------------------------------------------------
# Checkpoint loading and key mapping (real mode)
# ----------------------------------------------------------------------------------------------

class KeyMappingError(RuntimeError):
    pass


def _fmt_keys(keys, limit=40):
    keys = sorted(keys)
    s = "\n    ".join(keys[:limit])
    if len(keys) > limit:
        s += "\n    ... (%d more)" % (len(keys) - limit)
    return s


def load_mapped_state_dict(module: nn.Module, mapped: Dict[str, torch.Tensor],
                           known_unused: Dict[str, str], what: str) -> None:
    """Strict load: every module key must come from the checkpoint with the same shape, and
    every checkpoint key must either be used or be listed in known_unused (key -> reason)."""
    own = module.state_dict()
    missing = [k for k in own if k not in mapped]
    unexpected = [k for k in mapped if k not in own and k not in known_unused]
    shape_bad = ["%s: checkpoint %s vs module %s" % (k, tuple(mapped[k].shape), tuple(own[k].shape))
                 for k in own if k in mapped and tuple(mapped[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shape_bad:
        msg = ["%s: checkpoint does not map onto the module" % what]
        if missing:
            msg.append("  missing (module keys absent from the checkpoint):\n    " + _fmt_keys(missing))
        if unexpected:
            msg.append("  unexpected (checkpoint keys the module has no place for):\n    "
                       + _fmt_keys(unexpected))
        if shape_bad:
            msg.append("  shape mismatches:\n    " + _fmt_keys(shape_bad))
        raise KeyMappingError("\n".join(msg))
    unused = sorted(k for k in mapped if k not in own)
    if unused:
        reasons = sorted(set(known_unused[k] for k in unused))
        print("%s: %d checkpoint tensors intentionally unused (%s)" % (what, len(unused),
                                                                     "; ".join(reasons)))
    with torch.no_grad():
        for k, v in own.items():
            v.copy_(mapped[k].to(v.dtype))


def _load_torch_file(path: str) -> Dict[str, torch.Tensor]:
    obj = torch.load(path, map_location="cpu")
    return obj


def load_janus_checkpoint(folder: str) -> Dict[str, torch.Tensor]:
    """All tensors of a Hugging Face Janus folder whose key starts with vision_model. or
    aligner. (safetensors, sharded or not, or pytorch_model*.bin)."""
    files = sorted(os.listdir(folder))
    st = [f for f in files if f.endswith(".safetensors")]
    bins = [f for f in files if re.match(r"pytorch_model.*\.bin$", f)]
    out: Dict[str, torch.Tensor] = {}

    def keep(k):
        return k.startswith("vision_model.") or k.startswith("aligner.")

    if st:
        try:
            from safetensors.torch import load_file  # type: ignore
        except ImportError:
            raise SystemExit("%s holds .safetensors files but the safetensors package is not "
                             "installed (pip install safetensors, or convert to .bin)" % folder)
        for f in st:
            for k, v in load_file(os.path.join(folder, f)).items():
                if keep(k):
                    out[k] = v
    elif bins:
        for f in bins:
            sd = _load_torch_file(os.path.join(folder, f))
            if isinstance(sd, dict) and "state_dict" in sd and isinstance(sd["state_dict"], dict):
                sd = sd["state_dict"]
            for k, v in sd.items():
                if keep(k):
                    out[k] = v
            del sd
    else:
        raise SystemExit("%s: no *.safetensors or pytorch_model*.bin" % folder)
    if not out:
        raise SystemExit("%s: no vision_model.* / aligner.* tensors found" % folder)
    return out


def check_janus_config(folder: str, base: Dict) -> None:
    path = os.path.join(folder, "config.json")
    if not os.path.exists(path):
        print("warning: %s has no config.json; assuming Janus-Pro-1B" % folder)
        return
    with open(path) as f:
        cfg = json.load(f)
    vp = cfg.get("vision_config", {}).get("params", {})
    ap = cfg.get("aligner_config", {}).get("params", {})
    problems = []
    if vp.get("model_name", "siglip_large_patch16_384") != "siglip_large_patch16_384":
        problems.append("vision model_name %r" % vp.get("model_name"))
    if vp.get("image_size", 384) != base["image_size"]:
        problems.append("image_size %r" % vp.get("image_size"))
    if vp.get("select_layer", -1) != -1:
        problems.append("select_layer %r (pass --layer to choose explicitly)" % vp.get("select_layer"))
    if ap.get("projector_type", "mlp_gelu") != "mlp_gelu":
        problems.append("projector_type %r" % ap.get("projector_type"))
    if ap.get("depth", 2) != base["aligner"]["depth"]:
        problems.append("aligner depth %r" % ap.get("depth"))
    if ap.get("n_embed", 2048) != base["aligner"]["n_embed"]:
        problems.append("aligner n_embed %r" % ap.get("n_embed"))
    if ap.get("input_dim", 1024) != base["width"]:
        problems.append("aligner input_dim %r" % ap.get("input_dim"))
    if problems:
        raise SystemExit("%s does not look like Janus-Pro-1B: %s" % (path, ", ".join(problems)))


def map_janus_state_dict(sd: Dict[str, torch.Tensor], config: Dict
                         ) -> Tuple[Dict[str, torch.Tensor], Dict[str, str]]:
    """Janus keys -> JanusVisionEncoder keys.
      vision_model.vision_tower.<k>  -> vision_tower.<k>   (timm ViT names, unchanged)
      aligner.layers.<i>.<w|b>       -> aligner.layers.<i>.<w|b>
    Known-unused: the MAP head (attn_pool.*) unless the siglip_map variant, the aligner unless
    siglip_aligner, blocks past the selected layer, the final norm with --no-final-norm."""
    mapped: Dict[str, torch.Tensor] = {}
    unused: Dict[str, str] = {}
    depth = config["depth"]
    for k, v in sd.items():
        if k.startswith("vision_model.vision_tower."):
            nk = "vision_tower." + k[len("vision_model.vision_tower."):]
        elif k.startswith("aligner."):
            nk = k
        else:
            nk = k  # anything else under vision_model. is reported as unexpected
        mapped[nk] = v
        m = re.match(r"vision_tower\.blocks\.(\d+)\.", nk)
        if m and int(m.group(1)) >= depth:
            unused[nk] = "blocks after select_layer"
        elif nk.startswith("vision_tower.attn_pool.") and config["output"] != "map":
            unused[nk] = "MAP head (attn_pool) not applied by this variant"
        elif nk.startswith("aligner.") and config.get("aligner") is None:
            unused[nk] = "aligner not applied by this variant"
        elif nk.startswith("vision_tower.norm.") and not config.get("final_norm", True):
            unused[nk] = "final norm dropped (--no-final-norm)"
        elif nk.startswith("vision_tower.head.") or nk.startswith("vision_tower.fc_norm."):
            unused[nk] = "classifier head (Identity in Janus)"
    return mapped, unused


def load_uni3d_checkpoint(path: str) -> Dict[str, torch.Tensor]:
    obj = _load_torch_file(path)
    sd = obj
    if isinstance(obj, dict):
        for key in ("module", "state_dict", "model"):
            if key in obj and isinstance(obj[key], dict):
                sd = obj[key]
                break
    out = {}
    for k, v in sd.items():
        if not torch.is_tensor(v):
            continue
        while k.startswith("module."):
            k = k[len("module."):]
        out[k] = v
    return out


def map_uni3d_state_dict(sd: Dict[str, torch.Tensor], config: Dict
                         ) -> Tuple[Dict[str, torch.Tensor], Dict[str, str]]:
    """Uni3D keys (module. prefixes already stripped) -> Uni3DPointEncoder keys.
      point_encoder.<k> -> <k>
      visual.blocks.<i>.attn.q_proj/k_proj/v_proj.*   timm eva02_base (qkv_fused=False)
      visual.blocks.<i>.attn.qkv.weight + q_bias/v_bias   (timm fused layout) -> split
      visual.blocks.<i>.attn.q_bias / v_bias next to q_proj.weight (original EVA layout)
                                                      -> q_proj.bias / v_proj.bias
      encoder.first_conv.0.weight [128, 6, 1] -> [:, :3] when in_channels == 3 (xyz only)
    Known-unused: logit_scale, the Eva image stem (visual.patch_embed / pos_embed / cls_token),
    visual.head, rope buffers, and an all-zero k_bias."""
    mapped: Dict[str, torch.Tensor] = {}
    unused: Dict[str, str] = {}
    for k, v in sd.items():
        if k.startswith("point_encoder."):
            k = k[len("point_encoder."):]
        elif k == "logit_scale":
            mapped[k] = v
            unused[k] = "CLIP logit scale"
            continue
        m = re.match(r"(visual\.blocks\.\d+\.attn\.)(qkv\.weight|q_bias|k_bias|v_bias)$", k)
        if m and m.group(2) == "qkv.weight" and (v.dim() != 2 or v.shape[0] % 3 != 0):
            m = None    # not a fused [3 * dim, dim] weight: left as is, reported as unexpected
        if m:
            pre, what = m.groups()
            if what == "qkv.weight":
                q, kk, vv = v.chunk(3, dim=0)
                mapped[pre + "q_proj.weight"] = q
                mapped[pre + "k_proj.weight"] = kk
                mapped[pre + "v_proj.weight"] = vv
            elif what == "q_bias":
                mapped[pre + "q_proj.bias"] = v
            elif what == "v_bias":
                mapped[pre + "v_proj.bias"] = v
            else:
                if torch.count_nonzero(v).item() != 0:
                    raise KeyMappingError("%s is not zero; timm's EvaAttention has no k bias" % k)
                mapped[k] = v
                unused[k] = "zero k bias"
            continue
        if k == "encoder.first_conv.0.weight":
            cin = v.shape[1]
            want = config["in_channels"]
            if cin == 6 and want == 3:
                v = v[:, :3].contiguous()      # LaST0: xyz only, drop the rgb input channels
            elif cin != want:
                raise KeyMappingError("first conv has %d input channels, cannot make %d"
                                      % (cin, want))
        mapped[k] = v
        if (k.startswith("visual.patch_embed.") or k in ("visual.pos_embed", "visual.cls_token")
                or k.startswith("visual.head.") or ".rope." in k or k.startswith("visual.rope")):
            unused[k] = "Eva image stem / head / rope (Uni3D does not use them)"
    return mapped, unused


# ----------------------------------------------------------------------------------------------
# Tracing and saving
# ----------------------------------------------------------------------------------------------

def visual_example(config: Dict, batch: int, seed: int = 1) -> Tuple[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    s = config["image_size"]
    return (torch.rand(batch, 3, s, s, generator=g) * 2 - 1,)


def geometric_example(config: Dict, batch: int, groups: int = NUM_GROUP, k: int = GROUP_SIZE,
                      seed: int = 1) -> Tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    c = config["in_channels"]
    feats = (torch.rand(batch, groups, k, c, generator=g) - 0.5) * 0.2
    if c == 6:
        feats[..., 3:] = torch.rand(batch, groups, k, 3, generator=g)
    centers = (torch.rand(batch, groups, 3, generator=g) - 0.5) * 2
    return feats, centers


def example_inputs(kind: str, config: Dict, batch: int, **kw):
    return visual_example(config, batch) if kind == "visual" else geometric_example(config, batch, **kw)


def trace(module: nn.Module, example) -> torch.jit.ScriptModule:
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    # A fresh compilation unit per export. Traced module types are registered in torch's
    # global Python compilation unit (torch.jit._state._python_cu, which libtorch's
    # get_python_cu() looks up by name on every use); a type name already present there gets a
    # ___torch_mangle_N suffix, so without this a file's bytes would depend on what else the
    # process traced before it (e.g. on the --variants list).
    import torch.jit._state as jit_state
    cu = torch._C.CompilationUnit()
    jit_state._python_cu = cu
    with torch.no_grad():
        return torch.jit.trace(module, example, check_trace=False, _compilation_unit=cu)


def check_batches(kind, config, eager, traced, batches=(1, 2, 3), tol=1e-5,
                  min_cos: Optional[float] = None, **kw) -> float:
    """The traced module must equal the eager one at every batch size (shapes are symbolic):
    max |diff| <= tol, or, with min_cos (weights stored in bf16/fp16), cosine >= min_cos."""
    worst = 0.0
    with torch.no_grad():
        for b in batches:
            ex = example_inputs(kind, config, b, **kw)
            dev = next(eager.parameters()).device
            ex = tuple(t.to(dev) for t in ex)
            e = eager(*ex)
            t = traced(*ex)
            if tuple(e.shape) != tuple(t.shape):
                raise RuntimeError("batch %d: traced shape %s != eager %s" % (b, t.shape, e.shape))
            d = (e.float() - t.float()).abs().max().item()
            worst = max(worst, d)
            if min_cos is not None:
                cos = torch.nn.functional.cosine_similarity(
                    e.double().flatten(), t.double().flatten(), dim=0).item()
                if not cos >= min_cos:
                    raise RuntimeError("batch %d: cosine(traced, eager) %.6f < %g" % (b, cos, min_cos))
            elif not d <= tol:
                raise RuntimeError("batch %d: traced differs from eager by %g" % (b, d))
    return worst


def serialize_traced(traced: torch.jit.ScriptModule) -> bytes:
    """torch.jit.save into memory, then rewritten without the *.debug_pkl records.

    The debug records hold the Python call stack of the trace (absolute paths of this script
    and of torch, line numbers); dropping them makes the file independent of where the script
    and torch live and of unrelated edits to this file.  libtorch loads files without them
    (they only feed error messages).  The archive is written through torch's own
    PyTorchFileWriter (same zip layout, 64-byte aligned records) into a buffer, so the
    internal folder name is 'archive' whatever the output file is called."""
    buf = io.BytesIO()
    torch.jit.save(traced, buf)
    raw = buf.getvalue()
    names = [n.split("/", 1)[1] for n in zipfile.ZipFile(io.BytesIO(raw)).namelist()]
    reader = torch._C.PyTorchFileReader(io.BytesIO(raw))
    out = io.BytesIO()
    writer = torch._C.PyTorchFileWriter(out)
    version = None
    for n in names:
        if n.endswith(".debug_pkl"):
            continue
        if n == ".data/version":
            version = int(reader.get_record(n).decode().strip())
            continue
        data = reader.get_record(n)
        writer.write_record(n, data, len(data))
    if version is not None:
        writer.set_min_version(version)
    writer.write_end_of_file()
    del writer
    return out.getvalue()


def descriptive_fields(kind: str, config: Dict) -> Dict[str, str]:
    """The identity strings lastcot's encode recipe states for a file (stages/encode/options.h:
    architecture, layer, projection); they cannot be read back from a traced module."""
    if kind == "visual":
        layer = "final" if config.get("select_layer", -1) == -1 else \
            "select_layer=%d" % config["select_layer"]
        if not config.get("final_norm", True):
            layer += ",no_final_norm"
        proj = "map" if config["output"] == "map" else \
            ("janus_aligner" if config.get("aligner") else "none")
        return dict(architecture=ARCH_VISUAL, layer=layer, projection=proj)
    return dict(architecture=ARCH_GEOMETRIC, layer="final", projection="trans2embed",
                output=config["output"], input_channels="xyzrgb" if config["in_channels"] == 6
                else "xyz")


def sha256_bytes(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def export_one(kind: str, config: Dict, eager: nn.Module, path: str, trace_batch: int = 2,
               device: str = "cpu", check_tol: float = 1e-5, batches=(1, 2, 3),
               reload_batches=(1, 2, 3)) -> Dict:
    """Trace (fp32) at trace_batch, check batches 1..3 against eager, save, reload, check again.

    The traced graph holds no dtype: config["dtype"] other than fp32 only converts the stored
    weights (half the file); the caller (lastcot's TorchModule) casts module and inputs to its
    compute dtype anyway, as it does for fp32 files."""
    eager = eager.float().to(device).eval()
    t0 = time.time()
    ex = tuple(t.to(device) for t in example_inputs(kind, config, trace_batch))
    traced = trace(eager, ex)
    t_trace = time.time() - t0
    t1 = time.time()
    worst = check_batches(kind, config, eager, traced, batches, tol=check_tol)
    t_check = time.time() - t1
    t1 = time.time()
    store_dtype = dtype_from_name(config.get("dtype", "fp32"))
    traced = traced.cpu()
    if store_dtype != torch.float32:
        # Cast a reloaded copy: the traced module shares its parameters with `eager`.
        buf = io.BytesIO()
        torch.jit.save(traced, buf)
        buf.seek(0)
        traced = torch.jit.load(buf).to(store_dtype)
    data = serialize_traced(traced)
    with open(path, "wb") as f:
        f.write(data)
    t_save = time.time() - t1
    reloaded = torch.jit.load(path, map_location=device)
    if store_dtype != torch.float32:
        reloaded.float()
    t1 = time.time()
    worst = max(worst, check_batches(kind, config, eager, reloaded, reload_batches, tol=check_tol,
                                     min_cos=None if store_dtype == torch.float32 else 0.999))
    t_check += time.time() - t1
    digest = sha256_bytes(data)
    ins, outs = visual_io(config) if kind == "visual" else geometric_io(config)
    desc = descriptive_fields(kind, config)
    print("%s  %s  (%d bytes; trace %.1f s, checks %.1f s, save %.1f s; traced-vs-eager max "
          "|d| %.2e)\n    %s; input %s -> output %s" % (
              digest, path, len(data), t_trace, t_check, t_save, worst,
              ", ".join("%s=%s" % kv for kv in desc.items()),
              " + ".join("%s%s" % (i["name"], i["shape"]) for i in ins),
              " + ".join("%s%s" % (o["name"], o["shape"]) for o in outs)))
    return dict(file=os.path.basename(path), sha256=digest, size_bytes=len(data), **desc,
                kind=kind, config=config, inputs=ins, outputs=outs, trace_batch=trace_batch,
                checked_batches=sorted(set(batches) | set(reload_batches)),
                traced_vs_eager_max_abs=float("%.3g" % worst),
                torch_version=torch.__version__)


# ----------------------------------------------------------------------------------------------
# Reference preprocessing (numpy / PIL), mirrored bit for bit by the C++ pipeline
# ----------------------------------------------------------------------------------------------

JANUS_PREPROCESS = dict(mode="janus", image_size=384, min_size=14, mean=[0.5, 0.5, 0.5],
                        std=[0.5, 0.5, 0.5], resample="PIL.Image.BICUBIC",
                        background=[127, 127, 127], rescale="(x.astype(float64) * (1/255)).astype(float32)",
                        normalize="(x - mean) / std in float32")


def janus_resize_pad(img, image_size: int = 384, min_size: int = 14, mean=(0.5, 0.5, 0.5)):
    """Janus VLMImageProcessor.resize: PIL BICUBIC resize of the long side to image_size, then
    expand2square onto int(mean * 255) -> [3, S, S] uint8 (CHW)."""
    from PIL import Image
    width, height = img.size
    max_size = max(width, height)
    size = [max(int(height / max_size * image_size), min_size),
            max(int(width / max_size * image_size), min_size)]
    img = img.resize((size[1], size[0]), Image.BICUBIC)
    background = tuple(int(x * 255) for x in mean)
    w, h = img.size
    if w != h:
        side = max(w, h)
        sq = Image.new(img.mode, (side, side), background)
        sq.paste(img, (0, (w - h) // 2) if w > h else ((h - w) // 2, 0))
        img = sq
    return np.ascontiguousarray(np.array(img).transpose(2, 0, 1))  # CHW uint8


def janus_normalize(x: np.ndarray, mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5)) -> np.ndarray:
    """HF BaseImageProcessor.rescale (float64 * (1/255) -> float32) then normalize
    ((x - mean) / std in float32) of a CHW uint8 image."""
    x = (x.astype(np.float64) * (1 / 255)).astype(np.float32)
    m = np.array(mean, dtype=np.float32)[:, None, None]
    s = np.array(std, dtype=np.float32)[:, None, None]
    return ((x - m) / s).astype(np.float32)


def janus_preprocess(img, image_size: int = 384, min_size: int = 14,
                     mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5)) -> np.ndarray:
    """Janus VLMImageProcessor (image_processing_vlm.py) on a PIL RGB image -> [3, S, S] float32."""
    return janus_normalize(janus_resize_pad(img, image_size, min_size, mean), mean, std)


def janus_pixel_lut(mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5)) -> np.ndarray:
    """[3, 256] float32: the exact normalised value of every uint8 per channel."""
    u = np.tile(np.arange(256, dtype=np.uint8)[None, :, None], (3, 1, 1))
    return janus_normalize(u, mean, std)[:, :, 0]


def _d2(p: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Squared distances in float32, evaluated ((dx*dx) + (dy*dy)) + (dz*dz) (no FMA)."""
    d = p - c
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    return (dx * dx + dy * dy) + dz * dz


def fps_indices(p: np.ndarray, n: int) -> np.ndarray:
    """Farthest point sampling, float32: start at index 0, dist initialised to +inf, after
    picking l: dist = min(dist, d2(p, p_l)); next = argmax(dist), ties -> lowest index."""
    assert p.dtype == np.float32 and p.ndim == 2 and p.shape[1] == 3
    if n > len(p):
        raise ValueError("FPS of %d points from %d" % (n, len(p)))
    dist = np.full(len(p), np.inf, dtype=np.float32)
    out = np.empty(n, dtype=np.int64)
    last = 0
    for i in range(n):
        out[i] = last
        dist = np.minimum(dist, _d2(p, p[last]))
        last = int(np.argmax(dist))
    return out


GROUPING = dict(
    points="only points with mask == 1 (all points when no mask), in file order",
    fps=dict(num_group=NUM_GROUP, start_index=0, dist_init="+inf float32",
             update="dist[j] = min(dist[j], d2(p_j, p_last))", next="argmax(dist), ties -> lowest index"),
    knn=dict(group_size=GROUP_SIZE, order="ascending (d2, index)", query="centres in FPS order"),
    d2="float32: dx = x_j - x_c; ((dx*dx) + (dy*dy)) + (dz*dz), no fused multiply-add",
    features="features[g, k] = p[nbr] - c (float32), then rgb / float32(255) when C = 6",
    centers="centers[g] = c = p[fps[g]]",
    indices="fps_idx (int32 [G]) and knn_idx (uint16 [G, K]) index the real (mask == 1) points "
            "in file order",
    normalisation="none (the cloud is used in the coordinates of the file)")


def group_cloud(xyz: np.ndarray, rgb: Optional[np.ndarray] = None,
                mask: Optional[np.ndarray] = None, with_rgb: bool = False,
                num_group: int = NUM_GROUP, group_size: int = GROUP_SIZE):
    """The grouping the C++ pipeline implements (see GROUPING). Returns features [G, K, C],
    centers [G, 3], fps indices [G] and knn indices [G, K] (into the masked point array)."""
    p = np.ascontiguousarray(xyz, dtype=np.float32)
    col = None if rgb is None else np.ascontiguousarray(rgb)
    if mask is not None:
        keep = np.asarray(mask).astype(bool)
        p = p[keep]
        col = None if col is None else col[keep]
    if len(p) < max(num_group, group_size):
        raise ValueError("cloud has %d points, need >= %d" % (len(p), max(num_group, group_size)))
    fps = fps_indices(p, num_group)
    centers = p[fps]
    knn = np.empty((num_group, group_size), dtype=np.int64)
    for g in range(num_group):
        d2 = _d2(p, centers[g])
        knn[g] = np.argsort(d2, kind="stable")[:group_size]
    feats = p[knn] - centers[:, None, :]
    if with_rgb:
        c = col[knn].astype(np.float32) / np.float32(255)
        feats = np.concatenate([feats, c], axis=-1)
    return feats.astype(np.float32), centers.astype(np.float32), fps, knn


# ----------------------------------------------------------------------------------------------
# Fixture inputs
# ----------------------------------------------------------------------------------------------

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BRIDGE_TFRECORD = os.path.join(REPO, "tests/data/bridge_debug/1.0.0/"
                                     "bridge_dataset-train.tfrecord-00000-of-00001")
OPEN3D_RGBD = os.path.join(os.path.dirname(REPO), "shared/data/rgbd/open3d")
BRIDGE_JPEG_INDICES = (0, 15)        # two camera views of the first episode
OPEN3D_INTRINSICS = dict(fx=525.0, fy=525.0, cx=319.5, cy=239.5, depth_scale=1000.0)
CLOUD_POINTS = 1024


def bridge_jpegs(path: str) -> List[bytes]:
    """JPEG byte strings of a TFRecord, found by their FFD8FF start and the next FFD9 end."""
    with open(path, "rb") as f:
        data = f.read()
    out = []
    for m in re.finditer(b"\xff\xd8\xff", data):
        end = data.find(b"\xff\xd9", m.start())
        if end > 0:
            out.append(data[m.start():end + 2])
    return out


def backproject(depth_png: str, color_jpg: str, intr=OPEN3D_INTRINSICS):
    """Pinhole back-projection of a 16-bit millimetre depth PNG, colour from the registered
    JPEG; zero depth dropped; points in row-major pixel order (float64 maths, float32 out)."""
    from PIL import Image
    d = np.asarray(Image.open(depth_png)).astype(np.float64)
    rgb = np.asarray(Image.open(color_jpg).convert("RGB"))
    if d.shape != rgb.shape[:2]:
        raise ValueError("depth %s and colour %s differ in size" % (d.shape, rgb.shape))
    v, u = np.nonzero(d > 0)
    z = d[v, u] / intr["depth_scale"]
    x = (u - intr["cx"]) * z / intr["fx"]
    y = (v - intr["cy"]) * z / intr["fy"]
    return np.stack([x, y, z], axis=1).astype(np.float32), rgb[v, u].astype(np.uint8)


def make_cloud_inputs(out_dir: str) -> List[Dict]:
    """Three clouds from the Open3D RGB-D sample: frames 0 and 2 (FPS to 1024 points), and frame
    4 with 700 FPS points padded to 1024 by repeating points (mask 1 = real, 0 = padding,
    padding slots interleaved at positions 1, 4, 7, ..., each a copy of the point before it)."""
    cases = []
    for frame, n_real in (("00000", CLOUD_POINTS), ("00002", CLOUD_POINTS), ("00004", 700)):
        xyz, rgb = backproject(os.path.join(OPEN3D_RGBD, "depth", frame + ".png"),
                               os.path.join(OPEN3D_RGBD, "color", frame + ".jpg"))
        idx = fps_indices(xyz, n_real)
        xyz, rgb = xyz[idx], rgb[idx]
        if len(np.unique(xyz, axis=0)) != n_real:
            raise RuntimeError("frame %s: FPS points are not unique" % frame)
        name = "open3d_%s" % frame
        mask = None
        if n_real < CLOUD_POINTS:
            n_pad = CLOUD_POINTS - n_real
            pad_slots = set(range(1, CLOUD_POINTS, 3)[:n_pad])
            assert len(pad_slots) == n_pad
            mask = np.zeros(CLOUD_POINTS, dtype=np.uint8)
            px = np.empty((CLOUD_POINTS, 3), dtype=np.float32)
            pc = np.empty((CLOUD_POINTS, 3), dtype=np.uint8)
            j = 0
            for i in range(CLOUD_POINTS):
                if i in pad_slots:
                    px[i], pc[i] = px[i - 1], pc[i - 1]
                else:
                    px[i], pc[i], mask[i] = xyz[j], rgb[j], 1
                    j += 1
            assert j == n_real
            xyz, rgb = px, pc
            name += "_pad%d" % n_real
        files = dict(xyz="inputs/%s.xyz.npy" % name, rgb="inputs/%s.rgb.npy" % name)
        np.save(os.path.join(out_dir, files["xyz"]), xyz)
        np.save(os.path.join(out_dir, files["rgb"]), rgb)
        if mask is not None:
            files["mask"] = "inputs/%s.mask.npy" % name
            np.save(os.path.join(out_dir, files["mask"]), mask)
        cases.append(dict(name=name, files=files, xyz=xyz, rgb=rgb, mask=mask,
                          source="Open3D TestData RGBD frame %s, back-projected (fx=fy=525, "
                                 "cx=319.5, cy=239.5, depth/1000 m, zero depth dropped), FPS to "
                                 "%d points" % (frame, n_real)))
    return cases


def make_image_inputs(out_dir: str) -> List[Dict]:
    jpegs = bridge_jpegs(BRIDGE_TFRECORD)
    cases = []
    for i in BRIDGE_JPEG_INDICES:
        name = "bridge_jpeg%03d" % i
        rel = "inputs/%s.jpg" % name
        with open(os.path.join(out_dir, rel), "wb") as f:
            f.write(jpegs[i])
        cases.append(dict(name=name, file=rel, source="JPEG #%d (by FFD8 offset order) of "
                          "tests/data/bridge_debug/1.0.0/bridge_dataset-train.tfrecord-00000-of-00001" % i))
    name = "open3d_color_00000"
    rel = "inputs/%s.jpg" % name
    with open(os.path.join(OPEN3D_RGBD, "color", "00000.jpg"), "rb") as f:
        data = f.read()
    with open(os.path.join(out_dir, rel), "wb") as f:
        f.write(data)
    cases.append(dict(name=name, file=rel, source="Open3D TestData RGBD color/00000.jpg (640x480)"))
    return cases


# ----------------------------------------------------------------------------------------------
# Modes
# ----------------------------------------------------------------------------------------------

def _build_random(kind: str, config: Dict, seed: int) -> nn.Module:
    m = build_module(kind, config)
    randomize_(m, seed, first_conv_std=8.0 if kind == "geometric" else None)
    return m.eval()


def _shared_random_visual(base: Dict, seed: int) -> Dict[str, torch.Tensor]:
    """One random weight set covering tower + MAP head + aligner, so all visual variants of a
    run share weights (siglip == the aligner input of siglip_aligner, etc.)."""
    full = JanusVisionEncoder(visual_config(base, "siglip_map"))
    randomize_(full, seed)
    al = MlpProjector(base["width"], base["aligner"]["n_embed"], base["aligner"]["depth"])
    randomize_(al, seed + 1)
    sd = dict(full.state_dict())
    sd.update({"aligner." + k: v for k, v in al.state_dict().items()})
    return sd


def _load_subset(module: nn.Module, sd: Dict[str, torch.Tensor]) -> nn.Module:
    own = module.state_dict()
    missing = [k for k in own if k not in sd]
    if missing:
        raise RuntimeError("shared weights lack %s" % missing)
    module.load_state_dict({k: sd[k] for k in own}, strict=True)
    return module.eval()


def _write_json(path: str, obj) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def run_tiny_random(out_dir: str, seed: int = 0) -> None:
    from PIL import Image
    import PIL
    torch.manual_seed(seed)
    # One intra-op thread: with more, some reductions split differently and the references move
    # in the last bits (~1e-6), which would make regeneration depend on the machine.
    torch.set_num_threads(1)
    os.makedirs(os.path.join(out_dir, "inputs"), exist_ok=True)
    os.makedirs(os.path.join(out_dir, "references"), exist_ok=True)
    weights_note = "random (architecture fixture, seed %d)" % seed
    models = []
    eagers = {}

    shared = _shared_random_visual(TINY_VISUAL, seed)
    for variant in VISUAL_VARIANTS:
        cfg = visual_config(TINY_VISUAL, variant)
        m = _load_subset(JanusVisionEncoder(cfg), shared)
        fname = "tiny_random_%s.pt" % variant
        info = export_one("visual", cfg, m, os.path.join(out_dir, fname))
        info.update(variant=variant, weights=weights_note)
        models.append(info)
        eagers[fname] = ("visual", m)

    gcfg = geometric_config(TINY_UNI3D, rgb=False, cls=False)
    gm = _build_random("geometric", gcfg, seed)
    fname = "tiny_random_uni3d_xyz.pt"
    info = export_one("geometric", gcfg, gm, os.path.join(out_dir, fname))
    info.update(variant="xyz", weights=weights_note)
    models.append(info)
    eagers[fname] = ("geometric", gm)

    # References: eager modules, fp32, batch 1; the traced file must agree to 1e-6.
    cases = []
    images = make_image_inputs(out_dir)
    # The model input of one image, losslessly as uint8 (the resized + padded CHW image; the
    # float32 pixels are pixel_lut[c, u8], bit for bit) to stay inside the fixture budget.
    pixels_saved = "open3d_color_00000"
    lut = janus_pixel_lut()
    np.save(os.path.join(out_dir, "inputs/janus_pixel_lut.npy"), lut)
    for im in images:
        img = Image.open(os.path.join(out_dir, im["file"])).convert("RGB")
        u8 = janus_resize_pad(img)
        px = janus_normalize(u8)
        assert np.array_equal(px, np.take_along_axis(lut, u8.reshape(3, -1).astype(np.int64),
                                                     axis=1).reshape(px.shape))
        pix = None
        if im["name"] == pixels_saved:
            pix = dict(u8="inputs/%s.pixels_u8.npy" % im["name"], lut="inputs/janus_pixel_lut.npy",
                       pixels="float32 [3, 384, 384]: lut[c, u8[c, y, x]] (= janus_normalize(u8))")
            np.save(os.path.join(out_dir, pix["u8"]), u8)
        for fname, (kind, m) in eagers.items():
            if kind != "visual":
                continue
            # siglip (no aligner) is a prefix of siglip_aligner: its tokens are kept for the one
            # image whose pixels are stored, pooled vectors for all.
            keep_tokens = fname != "tiny_random_siglip.pt" or im["name"] == pixels_saved
            cases.append(_reference_case(out_dir, fname, m, (torch.from_numpy(px)[None],),
                                         dict(kind="image", name=im["name"], file=im["file"],
                                              source=im["source"], image_size=list(img.size),
                                              model_input=pix),
                                         dict(preprocessing=JANUS_PREPROCESS),
                                         save_tokens=keep_tokens))
    clouds = make_cloud_inputs(out_dir)
    for cl in clouds:
        for fname, (kind, m) in eagers.items():
            if kind != "geometric":
                continue
            with_rgb = m.in_channels == 6
            feats, centers, fps, knn = group_cloud(cl["xyz"], cl["rgb"], cl["mask"], with_rgb)
            stem = os.path.splitext(fname)[0]
            ref_dir = os.path.join(out_dir, "references", stem)
            os.makedirs(ref_dir, exist_ok=True)
            extra = dict(centers="references/%s/%s.centers.npy" % (stem, cl["name"]),
                         fps_indices="references/%s/%s.fps_idx.npy" % (stem, cl["name"]),
                         knn_indices="references/%s/%s.knn_idx.npy" % (stem, cl["name"]))
            np.save(os.path.join(out_dir, extra["centers"]), centers)
            np.save(os.path.join(out_dir, extra["fps_indices"]), fps.astype(np.int32))
            np.save(os.path.join(out_dir, extra["knn_indices"]), knn.astype(np.uint16))
            cases.append(_reference_case(
                out_dir, fname, m, (torch.from_numpy(feats)[None], torch.from_numpy(centers)[None]),
                dict(kind="cloud", name=cl["name"], files=cl["files"], source=cl["source"],
                     num_points=int(len(cl["xyz"])),
                     num_real_points=int(len(cl["xyz"]) if cl["mask"] is None else cl["mask"].sum())),
                dict(grouping=dict(GROUPING, with_rgb=with_rgb), outputs_extra=extra)))

    manifest = dict(
        description="Random-weight ARCHITECTURE FIXTURES of LaST0's frozen encoders (Janus-Pro-1B "
                    "SigLIP-L/16-384 + aligner, Uni3D-B); they carry no learned features.",
        generator="/usr/bin/python3 tools/export_encoders.py --tiny-random --out tests/data/encoders",
        weights=weights_note,
        torch_version=torch.__version__, numpy_version=np.__version__,
        pillow_version=PIL.__version__,
        tolerance=dict(cosine_min=0.9999, max_abs=1e-4),
        models=models,
        reference_cases=cases)
    _write_json(os.path.join(out_dir, "encoders.json"), manifest)
    _remove_stale(out_dir, manifest)
    print("wrote %s (%d models, %d reference cases)" % (os.path.join(out_dir, "encoders.json"),
                                                       len(models), len(cases)))


def _remove_stale(out_dir: str, manifest: Dict) -> None:
    """Deletes generated-looking files (inputs/*, references/**, tiny_random_*.pt) that this run
    did not write, so a regeneration never leaves an orphan fixture behind."""
    written = {m["file"] for m in manifest["models"]}

    def walk(v):
        if isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)
        elif isinstance(v, str) and (v.startswith("inputs/") or v.startswith("references/")):
            written.add(v)

    walk(manifest["reference_cases"])
    for root in ("inputs", "references"):
        for dirpath, _, files in os.walk(os.path.join(out_dir, root)):
            for f in files:
                rel = os.path.relpath(os.path.join(dirpath, f), out_dir)
                if rel not in written:
                    os.remove(os.path.join(out_dir, rel))
                    print("removed stale %s" % rel)
    for f in os.listdir(out_dir):
        if f.startswith("tiny_random_") and f.endswith(".pt") and f not in written:
            os.remove(os.path.join(out_dir, f))
            print("removed stale %s" % f)


def _reference_case(out_dir, fname, eager, inputs, input_info, extra,
                    save_tokens: bool = True) -> Dict:
    stem = os.path.splitext(fname)[0]
    ref_dir = os.path.join(out_dir, "references", stem)
    os.makedirs(ref_dir, exist_ok=True)
    with torch.no_grad():
        tokens = eager(*inputs)[0].numpy().astype(np.float32)          # [T, D]
        traced = torch.jit.load(os.path.join(out_dir, fname))
        t_tokens = traced(*inputs)[0].numpy()
    d = float(np.abs(tokens - t_tokens).max())
    if not d <= 1e-6:
        raise RuntimeError("%s on %s: traced differs from eager by %g" % (fname, input_info["name"], d))
    pooled = tokens.astype(np.float64).mean(axis=0).astype(np.float32)
    outs = dict(tokens="references/%s/%s.tokens.npy" % (stem, input_info["name"]),
                pooled="references/%s/%s.pooled.npy" % (stem, input_info["name"]))
    case = dict(model=fname, input=input_info)
    if save_tokens:
        np.save(os.path.join(out_dir, outs["tokens"]), tokens)
    else:
        del outs["tokens"]
        case["note"] = ("tokens not stored for this image (fixture budget); siglip's tokens are "
                        "the aligner input of siglip_aligner, whose tokens are stored")
    np.save(os.path.join(out_dir, outs["pooled"]), pooled)
    case.update({k: v for k, v in extra.items() if k != "outputs_extra"})
    outs.update(extra.get("outputs_extra", {}))
    case["outputs"] = outs
    case["tokens_shape"] = list(tokens.shape)
    case["pooled"] = "mean over the token axis in float64, cast to float32"
    case["traced_vs_eager_max_abs"] = float("%.3g" % d)
    return case


def run_full_size_random(out_dir: str, variants: List[str], seed: int = 0,
                         device: str = "cpu") -> None:
    torch.manual_seed(seed)
    os.makedirs(out_dir, exist_ok=True)
    models = []
    t0 = time.time()
    shared = _shared_random_visual(JANUS_PRO_1B_VISUAL, seed) if variants else None
    print("random SigLIP-L weights: %.1f s" % (time.time() - t0))
    for variant in variants:
        cfg = visual_config(JANUS_PRO_1B_VISUAL, variant)
        m = _load_subset(JanusVisionEncoder(cfg), shared)
        info = export_one("visual", cfg, m, os.path.join(out_dir, "full_random_%s.pt" % variant),
                          device=device, check_tol=1e-4, batches=(1, 3), reload_batches=(1,))
        info.update(variant=variant, weights="random (benchmark only, seed %d)" % seed)
        models.append(info)
        del m
    del shared
    gcfg = geometric_config(UNI3D_B, rgb=False, cls=False)
    gm = _build_random("geometric", gcfg, seed)
    info = export_one("geometric", gcfg, gm, os.path.join(out_dir, "full_random_uni3d_xyz.pt"),
                      device=device, check_tol=1e-4, batches=(1, 3), reload_batches=(1,))
    info.update(variant="xyz", weights="random (benchmark only, seed %d)" % seed)
    models.append(info)
    _write_json(os.path.join(out_dir, "encoders.json"),
                dict(description="FULL-SIZE random-weight encoders for benchmarks only",
                     torch_version=torch.__version__, models=models))
    print("total %.1f s" % (time.time() - t0))


def run_real(args) -> None:
    os.makedirs(args.out, exist_ok=True)
    manifest_path = os.path.join(args.out, "encoders.json")
    models = []
    if args.janus:
        check_janus_config(args.janus, JANUS_PRO_1B_VISUAL)
        t0 = time.time()
        sd = load_janus_checkpoint(args.janus)
        print("loaded %d Janus vision/aligner tensors in %.1f s" % (len(sd), time.time() - t0))
        for variant in args.variants:
            cfg = visual_config(JANUS_PRO_1B_VISUAL, variant, args.layer, not args.no_final_norm,
                                args.dtype)
            m = JanusVisionEncoder(cfg)
            mapped, unused = map_janus_state_dict(sd, cfg)
            load_mapped_state_dict(m, mapped, unused, "Janus %s" % variant)
            suffix = "" if args.layer == -1 else "_layer%d" % args.layer
            suffix += "" if not args.no_final_norm else "_nonorm"
            suffix += "" if args.dtype == "fp32" else "_" + args.dtype
            path = os.path.join(args.out, "janus_pro_1b_%s%s.pt" % (variant, suffix))
            info = export_one("visual", cfg, m, path, device=args.device,
                              check_tol=1e-4)
            info.update(variant=variant, weights="Janus-Pro-1B (%s)" % os.path.abspath(args.janus))
            models.append(info)
    if args.uni3d:
        t0 = time.time()
        sd = load_uni3d_checkpoint(args.uni3d)
        print("loaded %d Uni3D tensors in %.1f s" % (len(sd), time.time() - t0))
        cfg = geometric_config(UNI3D_B, args.rgb, args.cls, args.dtype)
        m = Uni3DPointEncoder(cfg)
        mapped, unused = map_uni3d_state_dict(sd, cfg)
        load_mapped_state_dict(m, mapped, unused, "Uni3D-B")
        name = "uni3d_b_%s%s%s.pt" % ("xyzrgb" if args.rgb else "xyz", "_cls" if args.cls else "",
                                      "" if args.dtype == "fp32" else "_" + args.dtype)
        info = export_one("geometric", cfg, m, os.path.join(args.out, name), device=args.device,
                          check_tol=1e-4)
        info.update(variant=("xyzrgb" if args.rgb else "xyz") + ("_cls" if args.cls else ""),
                    weights="Uni3D-B (%s)" % os.path.abspath(args.uni3d))
        models.append(info)
    old = []
    if os.path.exists(manifest_path):
        with open(manifest_path) as f:
            old = [m for m in json.load(f).get("models", [])
                   if m["file"] not in {n["file"] for n in models}]
    _write_json(manifest_path, dict(description="LaST0 frozen encoders exported from real "
                                                "checkpoints by tools/export_encoders.py",
                                    torch_version=torch.__version__, models=old + models))


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Real-checkpoint mode (--janus / --uni3d) is UNTESTED in the lastcot development "
               "environment (no checkpoints, no internet): it fails loudly, listing missing and "
               "unexpected keys, when a checkpoint does not map onto the modules.\n\n"
               "Examples:\n"
               "  /usr/bin/python3 tools/export_encoders.py --tiny-random --out tests/data/encoders\n"
               "  /usr/bin/python3 tools/export_encoders.py --janus ~/Janus-Pro-1B "
               "--uni3d ~/uni3d-b/model.pt --out models/\n"
               "  /usr/bin/python3 tools/export_encoders.py --full-size-random --out /tmp/enc")
    mode = p.add_argument_group("mode")
    mode.add_argument("--tiny-random", action="store_true",
                      help="write the random-weight test fixtures and references to --out")
    mode.add_argument("--full-size-random", action="store_true",
                      help="full-size architectures with random weights (benchmarks; ~1.6 GB)")
    mode.add_argument("--janus", metavar="DIR",
                      help="Hugging Face Janus-Pro-1B folder (safetensors or pytorch_model*.bin)")
    mode.add_argument("--uni3d", metavar="FILE", help="Uni3D-B checkpoint (model.pt / .pth)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--variants", default="siglip_aligner",
                   help="comma-separated visual variants: %s (default siglip_aligner; "
                        "--full-size-random default: siglip_aligner)" % ",".join(VISUAL_VARIANTS))
    p.add_argument("--layer", type=int, default=-1,
                   help="Janus select_layer: L <= 0 keeps depth+L+1 blocks, L > 0 keeps L blocks; "
                        "the final norm is still applied (as Janus' create_siglip_vit does) "
                        "unless --no-final-norm. Default -1 (all 24 blocks)")
    p.add_argument("--no-final-norm", action="store_true",
                   help="visual: return the residual stream after the last kept block, without "
                        "the ViT's final LayerNorm")
    p.add_argument("--rgb", action="store_true", help="Uni3D: C = 6 (xyz + rgb/255) input")
    p.add_argument("--cls", action="store_true", help="Uni3D: output the CLS token [B, 1, E]")
    p.add_argument("--dtype", default="fp32", choices=["fp32", "fp16", "bf16"],
                   help="dtype of the stored weights (default fp32). The graph is traced in "
                        "fp32 and holds no dtype: lastcot's TorchModule casts the module and its "
                        "float32 inputs to its own encode.dtype either way; fp16/bf16 only halve "
                        "the file")
    p.add_argument("--device", default="cpu",
                   help="device to trace and check on, e.g. cuda (weights are saved on CPU)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    modes = sum([a.tiny_random, a.full_size_random, bool(a.janus or a.uni3d)])
    if modes != 1:
        p.error("choose exactly one of --tiny-random, --full-size-random, --janus/--uni3d")
    a.variants = [v for v in a.variants.split(",") if v]
    for v in a.variants:
        if v not in VISUAL_VARIANTS:
            p.error("unknown visual variant %r" % v)
    return a


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.tiny_random:
        run_tiny_random(args.out, args.seed)
    elif args.full_size_random:
        run_full_size_random(args.out, args.variants, args.seed, args.device)
    else:
        run_real(args)
    return 0


if __name__ == "__main__":
    # Run through the importable module so TorchScript class names are always
    # __torch__.export_encoders.* (the same whether run as a script or imported).
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import export_encoders
    sys.exit(export_encoders.main())
