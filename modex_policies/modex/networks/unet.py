"""1D conditional U-Net over the action horizon with FiLM conditioning (Diffusion Policy).

Follows Diffusion Policy's ``ConditionalUnet1D`` (``cond_predict_scale=True``): every residual
block modulates its first conv block with a per-channel scale and bias predicted from the
global condition ``[step embedding || observation feature]``. Two MoDex changes: the input
may carry extra channels that are not denoised (the OS-augmented chunk, paper Sec.
"Opposition Space": 22 + 4 in, 22 out), and the FiLM parameters can be computed once for all
DDIM steps of a chunk (:meth:`film_parameters` + :meth:`denoise`), which removes the per-step
condition MLPs from the sampling loop.

Shape glossary:
    B   batch
    Tp  predicted action steps (horizon)
    Din input channels (D_a + 4 with OS conditioning)
    Dout output channels (D_a = 22)
    G   global condition size (T_o * per-step observation feature)
    S   number of diffusion timesteps evaluated together
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

#: FiLM parameters of one residual block: (scale, bias), each (S*B, C, 1).
Film = tuple[torch.Tensor, torch.Tensor]


class SinusoidalStepEmbedding(nn.Module):
    """Transformer sinusoidal embedding of the diffusion step (Diffusion Policy)."""

    def __init__(self, dim: int):
        super().__init__()
        half = dim // 2
        freqs = torch.exp(torch.arange(half, dtype=torch.float32) * -(math.log(10000) / (half - 1)))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        """(S,) -> (S, dim)."""
        arg = t.float()[:, None] * self.freqs[None]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int):
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Same maths as the Sequential, without three nested module calls: at batch 1 on a
        # CPU the per-call overhead is a noticeable share of a sampling step.
        conv, norm, _ = self
        h = F.conv1d(x, conv.weight, conv.bias, padding=conv.padding)
        return F.mish(F.group_norm(h, norm.num_groups, norm.weight, norm.bias, norm.eps))


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks, FiLM after the first, 1x1 residual projection where widths differ."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = Conv1dBlock(c_in, c_out, kernel_size, n_groups)
        self.block2 = Conv1dBlock(c_out, c_out, kernel_size, n_groups)
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.c_out = c_out

    def film(self, cond: torch.Tensor) -> Film:
        """(N, cond_dim) -> scale, bias (N, C, 1)."""
        sb = self.cond_encoder(cond).unsqueeze(-1)
        return sb[:, : self.c_out], sb[:, self.c_out :]

    def forward(self, x: torch.Tensor, film: Film) -> torch.Tensor:
        scale, bias = film
        h = torch.addcmul(bias, self.block1(x), scale)  # FiLM: scale * h + bias
        return self.block2(h) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Noise-prediction network epsilon_theta.

    Args:
        input_dim: Din, channels of the (OS-augmented) noisy chunk.
        output_dim: Dout, channels predicted (only the action part is denoised).
        global_cond_dim: G.
        step_embed_dim: diffusion-step embedding size (DP3: 128, Diffusion Policy: 256).
        down_dims: widths per level; the horizon is halved between levels.
        kernel_size: temporal kernel (DP3: 5).
        n_groups: GroupNorm groups (8).
    """

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        global_cond_dim: int,
        step_embed_dim: int = 128,
        down_dims: Sequence[int] = (512, 1024, 2048),
        kernel_size: int = 5,
        n_groups: int = 8,
    ):
        super().__init__()
        e = step_embed_dim
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(e), nn.Linear(e, 4 * e), nn.Mish(), nn.Linear(4 * e, e)
        )
        cond_dim = e + global_cond_dim
        dims = [input_dim, *down_dims]
        in_out = list(zip(dims[:-1], dims[1:]))

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        block(c_in, c_out),
                        block(c_out, c_out),
                        nn.Conv1d(c_out, c_out, 3, 2, 1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = down_dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        # As in Diffusion Policy every up level up-samples (L-1 down, L-1 up), and the skip of
        # the first level is never consumed.
        for c_in, c_out in reversed(in_out[1:]):
            self.up.append(
                nn.ModuleList(
                    [
                        block(2 * c_out, c_in),
                        block(c_in, c_in),
                        nn.ConvTranspose1d(c_in, c_in, 4, 2, 1),
                    ]
                )
            )
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], output_dim, 1),
        )
        self._blocks = [m for m in self.modules() if isinstance(m, ConditionalResidualBlock1D)]

    def film_parameters(
        self, timesteps: torch.Tensor, global_cond: torch.Tensor
    ) -> list[list[Film]]:
        """FiLM parameters of every block for S timesteps at once.

        Args:
            timesteps: (S,) int64.
            global_cond: (B, G).
        Returns:
            ``films[s][j]`` = (scale, bias) of block j at timestep s, each (B, C_j, 1).
        """
        s, b = timesteps.shape[0], global_cond.shape[0]
        step = self.step_encoder(timesteps)  # (S, E)
        cond = torch.cat(
            [step[:, None].expand(s, b, -1), global_cond[None].expand(s, b, -1)], dim=-1
        ).reshape(s * b, -1)
        per_block = [blk.film(cond) for blk in self._blocks]
        return [
            [
                (sc.view(s, b, *sc.shape[1:])[i], bi.view(s, b, *bi.shape[1:])[i])
                for sc, bi in per_block
            ]
            for i in range(s)
        ]

    def denoise(self, sample: torch.Tensor, films: list[Film]) -> torch.Tensor:
        """(B, Tp, Din) with one timestep's FiLM parameters -> (B, Tp, Dout)."""
        x = sample.transpose(1, 2)
        it = iter(films)
        skips = []
        for res1, res2, downsample in self.down:
            x = res2(res1(x, next(it)), next(it))
            skips.append(x)
            x = downsample(x)
        for res in self.mid:
            x = res(x, next(it))
        for res1, res2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(res2(res1(x, next(it)), next(it)))
        return self.final(x).transpose(1, 2)

    def forward(
        self, sample: torch.Tensor, timesteps: torch.Tensor, global_cond: torch.Tensor
    ) -> torch.Tensor:
        """One timestep per sample: sample (B, Tp, Din), timesteps (B,), cond (B, G)"""
        step = self.step_encoder(timesteps)
        cond = torch.cat([step, global_cond], dim=-1)
        films = [blk.film(cond) for blk in self._blocks]
        return self.denoise(sample, films)
