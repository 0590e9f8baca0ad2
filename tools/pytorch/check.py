#!/usr/bin/env python3
"""Checks the PyTorch network against the slcf engine on real frames, the state carried.

    check.py MODEL.safetensors DUMP.safetensors [SAVE.safetensors]

MODEL is `slcf export` of an f32 model; DUMP is `tests/examples/torch_dump.rs`'s file of the
same model (frames 0 and 1 of a sequence). Prints, per frame, the relative L2 distance of the
PyTorch f32 logits to the engine's and the share of equal labels; exits 1 when a frame misses
rel L2 <= 1e-5 or labels >= 99.99 %. With SAVE, also writes the network back with
`safetensors.torch.save_file` (what a training run ends with), for `slcf import`.
"""

import sys

import torch
from safetensors.torch import load_file

from slcf_torch import SlcfNet

REL_L2_MAX = 1e-5
LABELS_MIN = 99.99


def main():
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    net = SlcfNet.from_safetensors(sys.argv[1]).eval()
    d = load_file(sys.argv[2])
    cfg = net.cfg
    h, w = cfg.image
    voxpix = d["voxpix"].unsqueeze(0)
    voxdepth = d["voxdepth"].float().unsqueeze(0)
    state, ok = None, True
    with torch.no_grad():
        for f in (0, 1):
            rgb = d[f"rgb_f{f}"].permute(2, 0, 1).float().unsqueeze(0)
            image = (rgb - 128.0) / 128.0
            depth = d[f"depth_f{f}"].float().reshape(1, h * w)
            warp = None if f == 0 else (d["warp1_f1"].unsqueeze(0), d["warp2_f1"].unsqueeze(0))
            logits, state = net(image, depth, voxpix, voxdepth, warp=warp, state=state)
            ref = d[f"logits_f{f}"].unsqueeze(0)
            rel = (torch.linalg.vector_norm((logits - ref).double())
                   / torch.linalg.vector_norm(ref.double())).item()
            labels = logits.argmax(1)[0].to(torch.uint8)
            same = (labels == d[f"labels_f{f}"]).double().mean().item() * 100.0
            n = labels.numel()
            print(f"frame {f}: logits rel L2 {rel:.3e} (<= {REL_L2_MAX:g}), labels equal {same:.4f} % "
                  f"of {n} ({n - int(round(same * n / 100))} differ; >= {LABELS_MIN} %)")
            ok &= rel <= REL_L2_MAX and same >= LABELS_MIN
    if len(sys.argv) == 4:
        from safetensors.torch import save_file

        save_file(net.export_state(), sys.argv[3], metadata=net.metadata(net.cfg_name()))
        print(f"saved {sys.argv[3]}")
    print("check: ok" if ok else "check: FAILED")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
