"""SLCF-S / SLCF-T in PyTorch: the network of slcf-core, with the weights of `slcf export`.

The module computes what the engine's f32 path computes, from the same inputs, so that weights
trained here (on GPUs, with DistributedDataParallel) deploy unchanged with `slcf import`:

    net = SlcfNet.from_safetensors("slcf-s.safetensors")       # or SlcfNet(SLCF_S) to train
    state = None
    for frame in sequence:
        logits, state = net(frame.image, frame.depth, tables.voxpix, tables.voxdepth,
                             warp=(frame.warp1, frame.warp2) if state is not None else None,
                             state=state)
    safetensors.torch.save_file(net.export_state(), "trained.safetensors", metadata=net.metadata())

Per frame (batch dimension B first everywhere; docs/weights.md has the layouts):

- ``image``: float32 ``[B, 3, H, W]``, ``(rgb - 128) / 128`` of the top-left 1220 x 370 crop
  (divided by ``img_div``);
- ``depth``: the dense depth prior, float32 ``[B, H*W]`` in 1/256 m, 0 = no prior (the engine's
  depth completion of the sparse LiDAR depth: not learned, computed by the data pipeline);
- ``voxpix``: int64 ``[B, L1]``, image pixel ``row * W + col`` of each L1 voxel centre, -1
  outside the camera frustum; ``voxdepth``: float32 ``[B, L1]``, the voxel's depth in 1/256 m
  (both fixed per calibration);
- ``warp``: for frames after the first, the pull maps ``(warp1 [B, L1], warp2 [B, L2])``, int64,
  the flat index of the previous-frame voxel each voxel comes from, -1 outside;
- ``state``: the previous ``(h1, h2)`` (None: the learned initial state).

Volumes are NCDHW with (D, H, W) = the LiDAR grid's (x, y, z); flat voxel index
``(x * Y + y) * Z + z``. Returns the class logits ``[B, classes, X1, Y1, Z1]`` and the new state.
"""

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

CROP_W, CROP_H = 1220, 370


@dataclass(frozen=True)
class Config:
    """The network configuration (core/src/config.rs)."""

    img_div: int
    l1_scale: int
    enc: tuple
    lat: int
    ch: tuple
    classes: int
    sigma_m: float
    no_prior_weight: float
    init: str  # "full" or "per_channel"

    @property
    def image(self):
        return CROP_H // self.img_div, CROP_W // self.img_div

    def grid(self, level):
        s = self.l1_scale << level
        return 256 // s, 256 // s, 32 // s

    @staticmethod
    def from_metadata(m):
        ints = lambda k: tuple(int(x) for x in m[k].split(","))
        return Config(int(m["img_div"]), int(m["l1_scale"]), ints("enc"), int(m["lat"]), ints("ch"),
                      int(m["classes"]), float(m["sigma_m"]), float(m["no_prior_weight"]), m["init"])

    def metadata(self, name="custom"):
        j = lambda v: ",".join(str(x) for x in v)
        return {"format": "slcf", "format_version": "1", "config": name, "img_div": str(self.img_div),
                "l1_scale": str(self.l1_scale), "enc": j(self.enc), "lat": str(self.lat), "ch": j(self.ch),
                "classes": str(self.classes), "sigma_m": repr(self.sigma_m),
                "no_prior_weight": repr(self.no_prior_weight), "init": self.init}


SLCF_S = Config(1, 2, (16, 24, 32, 32), 8, (8, 16, 32), 20, 3.2, 1.0, "full")
SLCF_T = Config(2, 4, (8, 12, 16, 16), 4, (4, 8, 16), 20, 3.2, 1.0, "per_channel")

# (name, dims, stride, padding, dilation, relu) of every conv, in the engine's order.
LAYERS = [
    ("c0", 2, 2, 1, 1, True), ("c1", 2, 2, 1, 1, True), ("c2", 2, 2, 1, 1, True), ("c3", 2, 2, 1, 1, True),
    ("lat1", 2, 1, 0, 1, False), ("lat2", 2, 1, 0, 1, False), ("lat3", 2, 1, 0, 1, False),
    ("e1", 3, 1, 1, 1, True), ("d1", 3, 2, 1, 1, True), ("e2", 3, 1, 1, 1, True), ("d2", 3, 2, 1, 1, True),
    ("e3", 3, 1, 2, 2, True), ("u3", 3, 1, 1, 1, True), ("f2", 3, 1, 0, 1, True), ("u2", 3, 1, 1, 1, True),
    ("f1", 3, 1, 0, 1, True), ("hd", 3, 1, 1, 1, True), ("cls", 3, 1, 0, 1, False),
]


def _channels(cfg):
    e, c = cfg.enc, cfg.ch
    return {
        "c0": (3, e[0], 3), "c1": (e[0], e[1], 3), "c2": (e[1], e[2], 3), "c3": (e[2], e[3], 3),
        "lat1": (e[1], cfg.lat, 1), "lat2": (e[2], cfg.lat, 1), "lat3": (e[3], cfg.lat, 1),
        "e1": (c[0], c[0], 3), "d1": (c[0], c[1], 3), "e2": (c[1], c[1], 3), "d2": (c[1], c[2], 3),
        "e3": (c[2], c[2], 3), "u3": (c[2], c[1], 3), "f2": (2 * c[1], c[1], 1), "u2": (c[1], c[0], 3),
        "f1": (2 * c[0], c[0], 1), "hd": (c[0], c[0], 3), "cls": (c[0], cfg.classes, 1),
    }


class SlcfNet(nn.Module):
    """SLCF-S / SLCF-T. Parameter names are those of the safetensors file (docs/weights.md)."""

    def __init__(self, cfg: Config):
        super().__init__()
        self.cfg = cfg
        chans = _channels(cfg)
        self.spec = {}
        for name, dims, stride, pad, dil, relu in LAYERS:
            cin, cout, k = chans[name]
            conv = (nn.Conv2d if dims == 2 else nn.Conv3d)(cin, cout, k, stride=stride, padding=pad, dilation=dil)
            self.add_module(name, conv)
            self.spec[name] = relu
        shapes = []
        for level in (0, 1):
            c = cfg.ch[level]
            shapes.append((c, *cfg.grid(level)) if cfg.init == "full" else (c, 1, 1, 1))
        self.h1_init = nn.Parameter(torch.zeros(shapes[0]))
        self.h2_init = nn.Parameter(torch.zeros(shapes[1]))

    @staticmethod
    def from_safetensors(path, device="cpu", cfg=None):
        """The network with the weights and configuration of an `slcf export` file (``cfg``:
        the configuration, for a file without slcf's metadata)."""
        from safetensors import safe_open
        from safetensors.torch import load_file

        with safe_open(path, "pt") as f:
            meta = f.metadata() or {}
        net = SlcfNet(cfg or Config.from_metadata(meta))
        net.load_state_dict(load_file(path, device=device), strict=True)
        return net.to(device)

    def export_state(self):
        """The tensors for `safetensors.torch.save_file` (contiguous f32, on the CPU)."""
        return {k: v.detach().float().cpu().contiguous() for k, v in self.state_dict().items()}

    def metadata(self, name="custom"):
        """The `__metadata__` `slcf import` reads (configuration, GDP sigma, init variant)."""
        return self.cfg.metadata(name)

    def cfg_name(self):
        """`slcf-s`, `slcf-t` (whatever the init variant) or `custom`."""
        for name, base in (("slcf-s", SLCF_S), ("slcf-t", SLCF_T)):
            if Config(**{**base.__dict__, "init": self.cfg.init, "sigma_m": self.cfg.sigma_m,
                         "no_prior_weight": self.cfg.no_prior_weight}) == self.cfg:
                return name
        return "custom"

    def _conv(self, name, x):
        y = getattr(self, name)(x)
        return F.relu(y) if self.spec[name] else y

    def gdp(self, lats, depth, voxpix, voxdepth):
        """Gaussian depth-prior projection of the three laterals into L1 ([B, lat, L1])."""
        cfg = self.cfg
        h, w = cfg.image
        inside = voxpix >= 0
        p = voxpix.clamp(min=0)
        row, col = p // w, p % w
        total = 0
        for s, lat in enumerate(lats):
            stride = 4 << s
            hs, ws = lat.shape[-2:]
            idx = (row // stride).clamp(max=hs - 1) * ws + (col // stride).clamp(max=ws - 1)
            flat = lat.flatten(2)  # [B, C, hs*ws]
            total = total + torch.gather(flat, 2, idx.unsqueeze(1).expand(-1, flat.shape[1], -1))
        d = torch.gather(depth, 1, p)
        dz = (voxdepth - d) / 256.0
        wgt = torch.exp(-(dz * dz) / (2.0 * cfg.sigma_m * cfg.sigma_m))
        wgt = torch.where(d == 0, torch.full_like(wgt, cfg.no_prior_weight), wgt)
        wgt = torch.where(inside, wgt, torch.zeros_like(wgt))
        return total * wgt.unsqueeze(1)

    @staticmethod
    def warp(h, pull):
        """Pulls the previous state ([B, C, X, Y, Z]) through a warp map ([B, N]); -1 gives 0."""
        b, c = h.shape[:2]
        flat = h.flatten(2)
        idx = pull.clamp(min=0).unsqueeze(1).expand(-1, c, -1)
        out = torch.gather(flat, 2, idx) * (pull >= 0).unsqueeze(1).to(h.dtype)
        return out.view_as(h)

    def forward(self, image, depth, voxpix, voxdepth, warp=None, state=None):
        cfg = self.cfg
        b = image.shape[0]
        x = image
        enc = []
        for name in ("c0", "c1", "c2", "c3"):
            x = self._conv(name, x)
            enc.append(x)
        lats = [self._conv(f"lat{s + 1}", enc[s + 1]) for s in range(3)]
        g = self.gdp(lats, depth, voxpix, voxdepth).view(b, cfg.lat, *cfg.grid(0))
        e1 = self._conv("e1", g)
        d1 = self._conv("d1", e1)
        e2 = self._conv("e2", d1)
        d2 = self._conv("d2", e2)
        e3 = self._conv("e3", d2)
        u3 = self._conv("u3", e3)
        add2 = e2 + F.interpolate(u3, scale_factor=2, mode="nearest")
        if state is None:
            h1p = self.h1_init.expand(b, -1, *cfg.grid(0))
            h2p = self.h2_init.expand(b, -1, *cfg.grid(1))
        else:
            h1p = self.warp(state[0], warp[0])
            h2p = self.warp(state[1], warp[1])
        h2 = self._conv("f2", torch.cat([add2, h2p], 1))
        u2 = self._conv("u2", h2)
        add1 = e1 + F.interpolate(u2, scale_factor=2, mode="nearest")
        h1 = self._conv("f1", torch.cat([add1, h1p], 1))
        hd = self._conv("hd", h1)
        return self._conv("cls", hd), (h1, h2)
