#!/usr/bin/env python3
"""Builds SLCF-S as two ONNX graphs from the weights that `peer_dump` wrote (engine layout).

    export_onnx.py DUMP_DIR OUT_DIR

Writes OUT_DIR/slcf_s_2d.onnx and OUT_DIR/slcf_s_3d.onnx (f32, opset 17):

* 2D encoder: ``img`` (1x3x370x1220, (rgb-128)/128) -> c0..c3 (conv3x3 s2 p1 + ReLU) ->
  ``lat1``/``lat2``/``lat3`` (1x1 on c1/c2/c3, no ReLU).
* 3D U-Net with the two fusions, from what the engine's 3D part consumes: ``g`` (GDP output,
  1x8x128x128x16), ``h2in`` / ``h1in`` (the warped previous hidden states, 1x16x64x64x8 and
  1x8x128x128x16) -> e1, d1, e2, d2, e3 (dil 2), u3, add2 = e2 + up2(u3),
  f2 = ReLU(1x1x1(concat(add2, h2in))) = new ``h2``, u2(h2), add1 = e1 + up2(u2),
  f1 = ReLU(1x1x1(concat(add1, h1in))) = new ``h1``, hd, cls -> ``labels`` = argmax over classes
  (first maximum, as the engine). Outputs: labels (int64 1x128x128x16), h2, h1.

Not exported (no standard ONNX op, and not part of the benchmark): the depth prior, GDP and the
warp-map gather; the benchmark feeds the engine's own G and warped states instead.

Volumes are NCDHW with D = x, H = y, W = z, the engine's [c][x][y][z]; weights are the engine's
[cout][cin][kx][ky][kz] unchanged. up2 is Resize nearest, asymmetric, floor: out[x] = in[x // 2],
exactly the engine's add_upsampled.
"""

import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17


class Builder:
    def __init__(self, dump):
        self.dump = dump
        self.nodes = []
        self.inits = []
        self._n = 0

    def _name(self, base):
        self._n += 1
        return f"{base}_{self._n}"

    def const(self, name, arr):
        self.inits.append(numpy_helper.from_array(arr, name))
        return name

    def conv(self, x, layer, *, k, stride=1, pad=0, dil=1, relu=True, out=None):
        w = np.load(os.path.join(self.dump, f"w_{layer}.npy"))
        b = np.load(os.path.join(self.dump, f"b_{layer}.npy"))
        dims = w.ndim - 2
        assert w.shape[2:] == (k,) * dims, (layer, w.shape)
        wn = self.const(f"{layer}.weight", w.astype(np.float32))
        bn = self.const(f"{layer}.bias", b.astype(np.float32))
        y = out if (out and not relu) else f"{layer}_conv"
        self.nodes.append(
            helper.make_node(
                "Conv",
                [x, wn, bn],
                [y],
                name=layer,
                kernel_shape=[k] * dims,
                strides=[stride] * dims,
                pads=[pad] * (2 * dims),
                dilations=[dil] * dims,
            )
        )
        if not relu:
            return y
        r = out or f"{layer}_out"
        self.nodes.append(helper.make_node("Relu", [y], [r], name=f"{layer}_relu"))
        return r

    def up2_add(self, fine, coarse, name):
        scales = self.const(f"{name}.scales", np.array([1, 1, 2, 2, 2], np.float32))
        up = f"{name}_up"
        self.nodes.append(
            helper.make_node(
                "Resize",
                [coarse, "", scales],
                [up],
                name=f"{name}_resize",
                mode="nearest",
                coordinate_transformation_mode="asymmetric",
                nearest_mode="floor",
            )
        )
        self.nodes.append(helper.make_node("Add", [fine, up], [name], name=name))
        return name

    def fusion(self, added, hidden, layer, out):
        cat = f"{layer}_cat"
        self.nodes.append(helper.make_node("Concat", [added, hidden], [cat], name=f"{layer}_concat", axis=1))
        return self.conv(cat, layer, k=1, out=out)

    def model(self, name, inputs, outputs):
        g = helper.make_graph(self.nodes, name, inputs, outputs, self.inits)
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="slcf peer-bench")
        m.ir_version = 8
        m = onnx.shape_inference.infer_shapes(m)
        onnx.checker.check_model(m, full_check=True)
        return m


def vi(name, elem, shape):
    return helper.make_tensor_value_info(name, elem, shape)


def export_2d(dump):
    img = np.load(os.path.join(dump, "img_f1.npy"), mmap_mode="r")
    b = Builder(dump)
    x = "img"
    c = []
    for i in range(4):
        x = b.conv(x, f"c{i}", k=3, stride=2, pad=1)
        c.append(x)
    lats = [b.conv(c[s + 1], f"lat{s + 1}", k=1, relu=False, out=f"lat{s + 1}") for s in range(3)]
    shapes = [np.load(os.path.join(dump, f"lat{s + 1}_f1.npy"), mmap_mode="r").shape for s in range(3)]
    return b.model(
        "slcf_s_2d",
        [vi("img", TensorProto.FLOAT, list(img.shape))],
        [vi(n, TensorProto.FLOAT, list(s)) for n, s in zip(lats, shapes)],
    )


def export_3d(dump):
    shp = {n: list(np.load(os.path.join(dump, f"{n}_f1.npy"), mmap_mode="r").shape) for n in ("g", "h2in", "h1in")}
    b = Builder(dump)
    e1 = b.conv("g", "e1", k=3, pad=1)
    d1 = b.conv(e1, "d1", k=3, stride=2, pad=1)
    e2 = b.conv(d1, "e2", k=3, pad=1)
    d2 = b.conv(e2, "d2", k=3, stride=2, pad=1)
    e3 = b.conv(d2, "e3", k=3, pad=2, dil=2)
    u3 = b.conv(e3, "u3", k=3, pad=1)
    add2 = b.up2_add(e2, u3, "add2")
    h2 = b.fusion(add2, "h2in", "f2", out="h2")
    u2 = b.conv(h2, "u2", k=3, pad=1)
    add1 = b.up2_add(e1, u2, "add1")
    h1 = b.fusion(add1, "h1in", "f1", out="h1")
    hd = b.conv(h1, "hd", k=3, pad=1)
    logits = b.conv(hd, "cls", k=1, relu=False, out="logits")
    b.nodes.append(helper.make_node("ArgMax", [logits], ["labels"], name="argmax", axis=1, keepdims=0))
    l1 = shp["g"][2:]
    return b.model(
        "slcf_s_3d",
        [vi(n, TensorProto.FLOAT, shp[n]) for n in ("g", "h2in", "h1in")],
        [
            vi("labels", TensorProto.INT64, [1] + l1),
            vi("h2", TensorProto.FLOAT, shp["h2in"]),
            vi("h1", TensorProto.FLOAT, shp["h1in"]),
        ],
    )


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    dump, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    for name, m in (("slcf_s_2d", export_2d(dump)), ("slcf_s_3d", export_3d(dump))):
        path = os.path.join(out, f"{name}.onnx")
        onnx.save(m, path)
        n = sum(int(np.prod(t.dims)) for t in m.graph.initializer if t.name.endswith((".weight", ".bias")))
        print(f"wrote {path}: {len(m.graph.node)} nodes, {n} parameters")


if __name__ == "__main__":
    main()
