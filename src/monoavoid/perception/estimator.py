"""Load the depth CNN and estimate 9x16 depth maps (metres) from batches of camera images.

CPU inference uses channels_last and bf16 autocast where the CPU supports bf16 (AMX/AVX-512-BF16),
else fp32; `precision="fp32"` forces fp32. A test checks both agree to within 0.05 normalised units.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np
import torch

from monoavoid.perception.network import DepthNet, denormalise_depth, normalise_images
from monoavoid.registry import DEFAULT_DEPTH, load_weights
from monoavoid.weights_io import WeightsError

TRAIN_COMMAND = ("monoavoid collect-depth --out data/depth && "
                 "monoavoid train-depth --data data/depth --out runs/depth`, "
                 "then pass --weights runs/depth/best.safetensors or copy it to "
                 "`src/monoavoid/weights/depth.safetensors")


def bf16_supported() -> bool:
    """Whether this CPU runs bf16 matmuls natively (else autocast would be slower than fp32).

    oneDNN's own check also says yes on AVX-512 CPUs without AVX512-BF16 or AMX, where it emulates bf16: measured
    on a 2-core Xeon with AVX-512 and neither (2026-12-22), one 144x256 image took 18.1 ms in bf16 and 6.0 ms in
    fp32. So on x86 the CPU must also report one of the two native instruction sets."""
    try:
        if not (torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()):
            return False
        capabilities = torch.cpu.get_capabilities() if hasattr(torch.cpu, "get_capabilities") else None
    except (AttributeError, RuntimeError):
        return False
    x86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")
    if capabilities is None:
        return not x86  # an older torch cannot say which x86 CPU this is: fp32, the safe side
    if capabilities.get("architecture", "x86_64" if x86 else "") != "x86_64":
        return True  # e.g. aarch64, where oneDNN's check is of the BF16 extension itself
    return bool(capabilities.get("avx512_bf16") or capabilities.get("amx_bf16"))


def depth_precision() -> str:
    """What the depth CNN runs in here by default: "bf16", or "fp32-" + the instruction set torch dispatches to
    (e.g. "fp32-AVX2"). Flights differ between them (an episode can turn on one rounding), so evaluation
    records it beside its rows and the regression pins are kept per value."""
    return "bf16" if bf16_supported() else f"fp32-{torch.backends.cpu.get_cpu_capability()}"


class DepthEstimator:
    """Callable: images (B, H, W, 3) uint8 -> depth (B, 9, 16) float32 metres. Plugs into `DepthEstimate`."""

    def __init__(self, weights: str | Path | None = None, precision: str = "auto", threads: int | None = None) -> None:
        loaded = load_weights(DEFAULT_DEPTH if weights is None else weights, TRAIN_COMMAND)
        tensors, sidecar, path = loaded.tensors, loaded.sidecar, loaded.path
        config = sidecar.get("config", {})
        self.frames_in = int(config.get("frames_in", 1))
        self.max_depth_m = float(sidecar.get("max_depth_m", 30.0))
        self.net = DepthNet(self.frames_in)
        try:
            self.net.load_state_dict(tensors)
        except RuntimeError as error:
            raise WeightsError(f"weights file {path} does not hold a DepthNet with frames_in={self.frames_in} "
                               f"({error}); remake it with `{TRAIN_COMMAND}`") from error
        self.net.eval()
        # torch's stub of Module.to lacks the memory_format keyword that Module.to accepts
        self.net = self.net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        if precision not in ("auto", "bf16", "fp32"):
            raise ValueError(f"precision must be 'auto', 'bf16' or 'fp32', got {precision!r}")
        self.use_bf16 = precision == "bf16" or (precision == "auto" and bf16_supported())
        self.threads = threads
        self.sidecar = sidecar
        self.path = path

    @torch.inference_mode()
    def normalised(self, images: np.ndarray) -> torch.Tensor:
        """Network output (B, 9, 16) in [-1, 1] (float32) for images (B, H, W, 3b) uint8."""
        if self.threads is not None:
            torch.set_num_threads(self.threads)
        batch = torch.from_numpy(np.ascontiguousarray(images))
        if batch.ndim != 4 or batch.shape[-1] != 3 * self.frames_in or batch.dtype != torch.uint8:
            raise ValueError(f"images must be (B, H, W, {3 * self.frames_in}) uint8, "
                             f"got {tuple(batch.shape)} {batch.dtype}")
        x = normalise_images(batch).contiguous(memory_format=torch.channels_last)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.use_bf16):
            out = self.net(x)
        return out.float()[:, 0]

    def __call__(self, images: np.ndarray) -> np.ndarray:
        return denormalise_depth(self.normalised(images), self.max_depth_m).numpy().astype(np.float32)

    def describe(self) -> str:
        return json.dumps({"weights": str(self.path), "bf16": self.use_bf16, "frames_in": self.frames_in})


def with_estimated_depth(env, weights: str | Path | None = None):
    """`env` with the depth CNN's `depth_estimate` added to each observation (one thread: env workers share
    the cores)."""
    from monoavoid.sim.wrappers import DepthEstimate

    return DepthEstimate(env, DepthEstimator(weights, threads=1))
