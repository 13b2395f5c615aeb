"""The PyTorch ConvONet grid32 reference, timed as jaxsc's benchmarks time
jaxsc, so that jaxsc's speed reads as ratios against PyTorch on one machine.

  python benchmarks/bm_torch_reference.py [--json FILE]
  JAXSC_BENCH_QUICK=1 python benchmarks/bm_torch_reference.py  # smoke test

The model is the mugs `conv_onet_grid` network (binary, padding 1.5,
1,063,265 parameters, asserted) written in plain PyTorch the way the
official code builds it (shared/reference/method_brief.md section 1):
`GridLocalPoolPointNet` with a pytorch-3dunet `UNet3D` (f_maps 32/64/128,
GroupNorm, trilinear upsampling) and the fc_c-free `ResNetGridDecoder`. The
official encoder pools with `torch_scatter`, which does not install here;
torch's built-in `Tensor.scatter_reduce_` ("amax" and "mean",
`include_self=False`, empty cells 0) computes the same thing. Random
weights: the speed does not depend on them.

Records, inputs as in bm_encode / bm_decode / bm_meshing / bm_train_step
(one cloud of 3000 points uniform in [-0.5, 0.5]^3, queries uniform in the
cube [-1.25, 1.25]^3), float32, `torch.no_grad()` outside training, after
warm-up, `torch.set_num_threads(2)`:

* `torch_encode_ms`: PointNet + UNet3D on one cloud.
* `torch_decode_points_per_s`: the decoder on 100k points in one call.
* `torch_grad_points_per_s`: logits and d(sum of logits)/d(points) by
  autograd, 100k points in one call.
* `torch_dense128_s`: encode, then the decoder on the 128^3 voxel centres
  of the cube (jaxsc's `VoxelGrid` points, x slowest) in chunks of 100k
  (ConvONet's generator chunk), probabilities as `(128, 128, 128)`; no
  marching cubes.
* `torch_train_step_grid32_b32_s`: forward, BCE-with-logits on 2048
  queries with random 0/1 labels, backward and an AdamW (lr 1e-4) step, at
  batch 32 x 3000 points; median of 2 steps after a warm-up step (each
  takes tens of seconds).

`JAXSC_BENCH_QUICK=1` shrinks every size (10k queries, a 64^3 grid,
batch 2, one timed call, one thread) for a smoke test; the dense and
training record names then carry the smaller sizes, and every config says
`quick`. torch is optional: without it `run()` prints how to install it
(`pip install torch==2.13.0`) and returns no records. jaxsc is not needed
either; in a venv without it the records' `versions` lack it.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys

sys.path.insert(0, os.path.dirname(__file__))

import common  # noqa: E402
import numpy as np  # noqa: E402

try:
  import torch
  from torch import nn
  from torch.nn import functional as F
except ImportError:  # optional: run() says so and records nothing
  torch = None

# The model classes must be definable without torch, for run_all's import.
_Module = nn.Module if torch is not None else object
_Sequential = nn.Sequential if torch is not None else object

QUICK_ENV = "JAXSC_BENCH_QUICK"
NUM_PARAMS = 1_063_265  # method_brief.md 1.5, binary conv_onet_grid
PADDING = 1.5
RESOLUTION = 32
CHANNELS = 32
NUM_POINTS = 3000
TRAIN_QUERIES = 2048


def _sizes(quick: bool) -> dict:
  """Problem sizes and timing counts of the real or the quick mode."""
  if quick:
    return dict(threads=1, queries=10_000, grid=64, chunk=100_000, batch=2,
                iters=1, min_time=0.0, dense_iters=1, train_iters=1)
  # Threads 2: the project's reference machine has 2 cores.
  return dict(threads=2, queries=100_000, grid=128, chunk=100_000,
              batch=32, iters=10, min_time=2.0, dense_iters=3,
              train_iters=2)


def normalize(p):
  """Net-frame points to unit-cube coordinates, `p / (1 + pad) + 0.5`."""
  return p / (1.0 + PADDING) + 0.5


class ResnetBlockFC(_Module):
  """`fc_1(relu(fc_0(relu(x)))) + shortcut(x)`, fc_1 zero-initialised."""

  def __init__(self, size_in: int, size_out: int):
    super().__init__()
    size_h = min(size_in, size_out)
    self.fc_0 = nn.Linear(size_in, size_h)
    self.fc_1 = nn.Linear(size_h, size_out)
    self.shortcut = (nn.Linear(size_in, size_out, bias=False)
                     if size_in != size_out else None)
    nn.init.zeros_(self.fc_1.weight)

  def forward(self, x):
    """`(..., size_in) -> (..., size_out)`."""
    h = self.fc_1(F.relu(self.fc_0(F.relu(x))))
    return h + (x if self.shortcut is None else self.shortcut(x))


class SingleConv(_Sequential):
  """pytorch-3dunet's "gcr": GroupNorm, 3^3 conv without bias, ReLU."""

  def __init__(self, c_in: int, c_out: int):
    # pytorch-3dunet falls back to one group below 8 channels.
    super().__init__(nn.GroupNorm(8 if c_in >= 8 else 1, c_in),
                     nn.Conv3d(c_in, c_out, 3, padding=1, bias=False),
                     nn.ReLU(inplace=True))


class DoubleConv(_Sequential):
  """Two SingleConvs; on the encoder path the first has `max(out/2, in)`
  outputs, on the decoder path `out`, as in pytorch-3dunet."""

  def __init__(self, c_in: int, c_out: int, encoder: bool):
    mid = max(c_out // 2, c_in) if encoder else c_out
    super().__init__(SingleConv(c_in, mid), SingleConv(mid, c_out))


class UNet3D(_Module):
  """pytorch-3dunet UNet3D, f_maps (32, 64, 128), trilinear upsampling."""

  def __init__(self, channels: int = CHANNELS, f_maps=(32, 64, 128)):
    super().__init__()
    ins = (channels,) + tuple(f_maps[:-1])
    self.encoders = nn.ModuleList(
      DoubleConv(i, o, encoder=True) for i, o in zip(ins, f_maps,
                                                     strict=True))
    self.decoders = nn.ModuleList(
      DoubleConv(f_maps[k] + f_maps[k + 1], f_maps[k], encoder=False)
      for k in reversed(range(len(f_maps) - 1)))
    self.pool = nn.MaxPool3d(2)
    self.final_conv = nn.Conv3d(f_maps[0], channels, 1)

  def forward(self, x):
    """`(B, C, R, R, R) -> (B, C, R, R, R)`."""
    skips = []
    for level, encoder in enumerate(self.encoders):
      x = encoder(self.pool(x) if level else x)
      skips.insert(0, x)
    for decoder, skip in zip(self.decoders, skips[1:], strict=True):
      # align_corners=False is F.interpolate's default, as the fork runs it.
      x = F.interpolate(x, size=skip.shape[2:], mode="trilinear",
                        align_corners=False)
      x = decoder(torch.cat([skip, x], dim=1))
    return self.final_conv(x)


class GridLocalPoolPointNet(_Module):
  """PointNet with local max-pooling in 32^3 cells, scatter-mean to a grid,
  then the UNet3D; `(B, N, 3) -> (B, 32, R, R, R)`, layout `[z, y, x]`."""

  def __init__(self, channels: int = CHANNELS, hidden: int = 32,
               n_blocks: int = 5, resolution: int = RESOLUTION):
    super().__init__()
    self.resolution = resolution
    self.fc_p = nn.Linear(3, 2 * hidden)
    self.blocks = nn.ModuleList(
      ResnetBlockFC(2 * hidden, hidden) for _ in range(n_blocks))
    self.fc_c = nn.Linear(hidden, channels)
    self.unet = UNet3D(channels)

  def cell_index(self, p):
    """`(B, 1, N)` flat cell `ix + R (iy + R iz)` of every point."""
    r = self.resolution
    ijk = (normalize(p) * r).floor().clamp(0, r - 1).long()
    flat = ijk[..., 0] + r * (ijk[..., 1] + r * ijk[..., 2])
    return flat.unsqueeze(1)

  def _scatter(self, index, x, reduce: str):
    # (B, N, C) point features into (B, C, R^3) cells; cells without a
    # point keep the zeros, as torch_scatter leaves them.
    b, _, c = x.shape
    out = x.new_zeros(b, c, self.resolution**3)
    return out.scatter_reduce_(2, index.expand(-1, c, -1),
                               x.transpose(1, 2), reduce=reduce,
                               include_self=False)

  def forward(self, p):
    """Feature volume of a batch of clouds."""
    index = self.cell_index(p)
    net = self.blocks[0](self.fc_p(p))
    for block in self.blocks[1:]:
      cells = self._scatter(index, net, "amax")
      pooled = cells.gather(2, index.expand(-1, net.shape[2], -1))
      net = block(torch.cat([net, pooled.transpose(1, 2)], dim=2))
    grid = self._scatter(index, self.fc_c(F.relu(net)), "mean")
    r = self.resolution
    return self.unet(grid.view(p.shape[0], -1, r, r, r))


class ResNetGridDecoder(_Module):
  """Trilinear features plus a 5-block MLP, `(B, M, 3) -> (B, M)` logits;
  no per-block fc_c, as `c_dim == hidden`."""

  def __init__(self, channels: int = CHANNELS, n_blocks: int = 5):
    super().__init__()
    self.fc_p = nn.Linear(3, channels)
    self.blocks = nn.ModuleList(
      ResnetBlockFC(channels, channels) for _ in range(n_blocks))
    self.fc_o = nn.Linear(channels, 1)

  def forward(self, p, vol):
    """Logits of query points `p` in the field `vol`."""
    b, m, _ = p.shape
    grid = (2.0 * normalize(p) - 1.0).view(b, 1, 1, m, 3)
    feat = F.grid_sample(vol, grid, mode="bilinear", padding_mode="zeros",
                         align_corners=True)
    feat = feat.view(b, vol.shape[1], m).transpose(1, 2)
    net = self.fc_p(p)
    for block in self.blocks:
      net = block(net + feat)
    return self.fc_o(F.relu(net)).squeeze(-1)


class ConvONetGrid(_Module):
  """The binary conv_onet_grid model: `encoder` and `decoder`."""

  def __init__(self):
    super().__init__()
    self.encoder = GridLocalPoolPointNet()
    self.decoder = ResNetGridDecoder()

  def forward(self, cloud, queries):
    """`(B, N, 3), (B, M, 3) -> (B, M)` logits."""
    return self.decoder(queries, self.encoder(cloud))


def make_model(train: bool = False) -> ConvONetGrid:
  """The model, its parameter count checked against the official one."""
  model = ConvONetGrid()
  count = sum(p.numel() for p in model.parameters())
  assert count == NUM_PARAMS, f"{count} parameters, expected {NUM_PARAMS}"
  # Frozen weights: the inference figures pay for no parameter gradients.
  return model.train(train).requires_grad_(train)


def uniform(rng, low: float, high: float, shape):
  """A float32 torch tensor uniform in `[low, high)`."""
  return torch.from_numpy(rng.uniform(low, high, shape).astype(np.float32))


def grid_points(resolution: int, start: int, stop: int):
  """Voxel centres `start:stop` of jaxsc's `VoxelGrid`, x slowest."""
  half = (1.0 + PADDING) / 2.0
  flat = torch.arange(start, stop)
  ijk = torch.stack([flat // resolution**2, (flat // resolution)
                     % resolution, flat % resolution], dim=-1)
  return (-half + (ijk.float() + 0.5) * (2.0 * half / resolution))


def dense_probabilities(model, cloud, resolution: int, chunk: int):
  """Encode, then the occupancy probabilities on the grid, chunk by chunk."""
  vol = model.encoder(cloud)
  probs = torch.empty(resolution**3)
  for start in range(0, resolution**3, chunk):
    stop = min(start + chunk, resolution**3)
    points = grid_points(resolution, start, stop)[None]
    probs[start:stop] = torch.sigmoid(model.decoder(points, vol))[0]
  return probs.view(resolution, resolution, resolution)


def _versions() -> dict:
  try:
    out = common.versions()
  except importlib.metadata.PackageNotFoundError:
    # common.versions() requires jaxsc, which a torch-only venv lacks.
    out = {"python": platform.python_version(), "numpy": np.__version__}
  return {**out, "torch": torch.__version__}


def _record(name: str, value: float, unit: str, lower_is_better: bool,
            config: dict) -> dict:
  """`common.record`'s dict, torch in its versions, jaxsc optional."""
  return {"name": name, "value": float(value), "unit": unit,
          "lower_is_better": bool(lower_is_better), "config": config,
          "device": common.device(), "versions": _versions()}


def time_inference(sizes: dict, config: dict) -> list[dict]:
  """Encode, decode, gradient and dense-grid records."""
  model = make_model()
  rng = np.random.default_rng(0)
  cloud = uniform(rng, -0.5, 0.5, (1, NUM_POINTS, 3))
  queries = uniform(rng, -1.25, 1.25, (1, sizes["queries"], 3))
  timing = dict(warmup=1, iters=sizes["iters"], min_time=sizes["min_time"])
  records = []
  with torch.no_grad():
    seconds, _ = common.time_call(lambda: model.encoder(cloud), **timing)
    records.append(_record("torch_encode_ms", 1e3 * seconds, "ms", True,
                           {**config, "points": NUM_POINTS, "batch": 1}))
    # no_grad, not inference_mode: the gradient below saves `vol`.
    vol = model.encoder(cloud)
    seconds, _ = common.time_call(lambda: model.decoder(queries, vol),
                                  **timing)
  info = {**config, "points_per_call": sizes["queries"], "chunk_size": None}
  records.append(_record("torch_decode_points_per_s",
                         sizes["queries"] / seconds, "points/s", False,
                         info))
  points = queries.clone().requires_grad_()

  def logits_and_grad():
    logits = model.decoder(points, vol)
    return logits, torch.autograd.grad(logits.sum(), points)[0]

  seconds, _ = common.time_call(logits_and_grad, **timing)
  records.append(_record("torch_grad_points_per_s",
                         sizes["queries"] / seconds, "points/s", False,
                         {**info, "of": "logit"}))
  res, chunk = sizes["grid"], sizes["chunk"]
  with torch.no_grad():
    seconds, _ = common.time_call(
      lambda: dense_probabilities(model, cloud, res, chunk), warmup=1,
      iters=sizes["dense_iters"])
  records.append(_record(
    f"torch_dense{res}_s", seconds, "s", True,
    {**config, "resolution": res, "chunk_size": chunk, "points": NUM_POINTS,
     "stages": "encode, sigmoid probabilities on the grid; no marching "
               "cubes"}))
  return records


def time_train_step(sizes: dict, config: dict) -> dict:
  """One AdamW training step at `batch x 3000` points, 2048 queries."""
  model = make_model(train=True)
  optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
  rng = np.random.default_rng(1)
  batch = sizes["batch"]
  cloud = uniform(rng, -0.5, 0.5, (batch, NUM_POINTS, 3))
  queries = uniform(rng, -1.25, 1.25, (batch, TRAIN_QUERIES, 3))
  labels = torch.from_numpy(
    rng.integers(0, 2, (batch, TRAIN_QUERIES)).astype(np.float32))

  def train_step():
    optimizer.zero_grad(set_to_none=True)
    loss = F.binary_cross_entropy_with_logits(model(cloud, queries), labels)
    loss.backward()
    optimizer.step()
    return loss.item()

  seconds, _ = common.time_call(train_step, warmup=1,
                                iters=sizes["train_iters"])
  print(f"torch train step b{batch}: {seconds:.3f} s", flush=True,
        file=sys.stderr)
  return _record(
    f"torch_train_step_grid32_b{batch}_s", seconds, "s", True,
    {**config, "batch": batch, "points": NUM_POINTS,
     "queries": TRAIN_QUERIES, "params": NUM_PARAMS,
     "optimizer": "AdamW lr 1e-4", "loss": "BCE with logits, mean"})


def run() -> list[dict]:
  """The PyTorch reference records (module docstring); [] without torch."""
  if torch is None:
    print("bm_torch_reference: torch is not installed; "
          "pip install torch==2.13.0", file=sys.stderr)
    return []
  quick = os.environ.get(QUICK_ENV, "") not in ("", "0")
  sizes = _sizes(quick)
  torch.set_num_threads(sizes["threads"])
  torch.manual_seed(0)
  config = {"arch": "conv_onet_grid", "framework": "torch",
            "torch": torch.__version__, "threads": torch.get_num_threads(),
            "quick": quick}
  return time_inference(sizes, config) + [time_train_step(sizes, config)]


if __name__ == "__main__":
  common.main(run)
