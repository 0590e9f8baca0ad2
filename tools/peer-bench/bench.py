#!/usr/bin/env python3
"""Peer benchmark: SLCF-S in ONNX Runtime and OpenVINO against the slcf engine, side by side.

    bench.py --dump DUMP_DIR --onnx ONNX_DIR [--slcf target/release/slcf] [--data KITTI_ROOT]
             [--rounds 7] [--iters 3] [--frames 5] [--f32-frames 2] [--threads 1,2]

1. Checks that ONNX Runtime f32 on the exported graphs reproduces the engine on the dumped real
   frame: labels of the 3D graph vs the engine's f32 labels (must be >= 99.9% of the L1 voxels,
   else exit 1), and the 2D graph's laterals vs the engine's.
2. Quantizes both graphs to int8 (onnxruntime.quantization.quantize_static, QDQ, per-channel
   symmetric int8 weights, uint8 activations, MinMax calibration on the two dumped frames) and
   reports every peer's label agreement with the engine's f32 labels.
3. Times, in the same run and interleaved over `--rounds` rounds: ORT f32 / int8 and OpenVINO
   f32 / int8 (and bf16 where the CPU has it) at each thread count, each a 2D run plus a 3D run
   on the dumped frame-1 inputs; and `slcf bench` (int8 and f32 models, `--kernels auto` = one
   thread and `two-threads`), whose per-stage medians give the same network (the conv and add
   stages) next to its whole frame (which also holds prep, depth prior, GDP and warp maps, work
   the peers are not asked to do). Prints medians (peers: over every timed iteration of every
   round; ours: over the rounds' medians) and the ratios ours / peer (below 1: ours faster),
   both as the ratio of those medians and as the median over rounds of the same-round ratio
   (robust to a load that drifts between rounds on a shared machine).
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import time

import numpy as np

# Stages of `slcf bench` that the exported graphs compute.
STAGES_2D = ["c0", "c1", "c2", "c3", "lat1", "lat2", "lat3"]
STAGES_3D = ["e1", "d1", "e2", "d2", "e3", "u3", "add2", "f2", "u2", "add1", "f1", "hd", "cls"]
INPUTS_3D = ("g", "h2in", "h1in")


def load(dump, name):
    return np.load(os.path.join(dump, f"{name}.npy"))


def feeds(dump, frame):
    return (
        {"img": load(dump, f"img_f{frame}")},
        {n: load(dump, f"{n}_f{frame}") for n in INPUTS_3D},
    )


# ------------------------------------------------------------------------------------ quantize


def quantize(dump, onnx_dir):
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    class Frames(CalibrationDataReader):
        def __init__(self, which):
            self.it = iter([feeds(dump, f)[which] for f in (0, 1)])

        def get_next(self):
            return next(self.it, None)

    for which, net in ((0, "2d"), (1, "3d")):
        src = os.path.join(onnx_dir, f"slcf_s_{net}.onnx")
        dst = os.path.join(onnx_dir, f"slcf_s_{net}.int8.onnx")
        quantize_static(
            src,
            dst,
            Frames(which),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
        )
        print(f"quantized {dst}")


# ------------------------------------------------------------------------------------- runners


class OrtRunner:
    def __init__(self, onnx_dir, prec, threads, feed2d, feed3d):
        import onnxruntime as ort

        self.name = f"ORT {prec}"
        self.threads = threads
        suffix = ".int8" if prec == "int8" else ""
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.s2 = ort.InferenceSession(
            os.path.join(onnx_dir, f"slcf_s_2d{suffix}.onnx"), so, providers=["CPUExecutionProvider"]
        )
        self.s3 = ort.InferenceSession(
            os.path.join(onnx_dir, f"slcf_s_3d{suffix}.onnx"), so, providers=["CPUExecutionProvider"]
        )
        self.f2, self.f3 = feed2d, feed3d

    def run2d(self):
        return self.s2.run(None, self.f2)

    def run3d(self):
        return self.s3.run(None, self.f3)[0]


class OvRunner:
    def __init__(self, core, onnx_dir, prec, threads, feed2d, feed3d):
        self.name = f"OpenVINO {prec}"
        self.threads = threads
        suffix = ".int8" if prec == "int8" else ""
        cfg = {
            "INFERENCE_NUM_THREADS": threads,
            "NUM_STREAMS": 1,
            "PERFORMANCE_HINT": "LATENCY",
            "INFERENCE_PRECISION_HINT": "bf16" if prec == "bf16" else "f32",
            "ENABLE_CPU_PINNING": False,
        }
        self.c2 = core.compile_model(core.read_model(os.path.join(onnx_dir, f"slcf_s_2d{suffix}.onnx")), "CPU", cfg)
        self.c3 = core.compile_model(core.read_model(os.path.join(onnx_dir, f"slcf_s_3d{suffix}.onnx")), "CPU", cfg)
        self.r2 = self.c2.create_infer_request()
        self.r3 = self.c3.create_infer_request()
        self.f2, self.f3 = feed2d, feed3d
        self.labels_out = self.c3.output("labels")
        self.int8_convs = sum(
            1
            for op in self.c3.get_runtime_model().get_ordered_ops()
            if op.get_rt_info()["layerType"].astype(str) == "Convolution"
            and op.get_rt_info()["runtimePrecision"].astype(str) in ("u8", "i8")
        )

    def run2d(self):
        return self.r2.infer(self.f2, share_inputs=True, share_outputs=True)

    def run3d(self):
        self.r3.infer(self.f3, share_inputs=True, share_outputs=True)
        return self.r3.get_tensor(self.labels_out).data


def time_peer(r, iters):
    t2, t3, tn = [], [], []
    for _ in range(iters):
        a = time.perf_counter()
        r.run2d()
        b = time.perf_counter()
        r.run3d()
        c = time.perf_counter()
        t2.append((b - a) * 1e3)
        t3.append((c - b) * 1e3)
        tn.append((c - a) * 1e3)
    return t2, t3, tn


# ---------------------------------------------------------------------------------------- ours

STAGE_RE = re.compile(r"^(\S.*?)\s+([0-9.]+)\s+[0-9.]+%")
FRAME_RE = re.compile(r"whole frame median ([0-9.]+) ms")


def run_ours(slcf, data, model, kernels, frames):
    cmd = [slcf, "bench", "--model", model, "--frames", str(frames), "--kernels", kernels, "--data", data]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    stages = {}
    frame = None
    for line in out.splitlines():
        m = STAGE_RE.match(line)
        if m:
            stages[m.group(1)] = float(m.group(2))
        m = FRAME_RE.search(line)
        if m:
            frame = float(m.group(1))
    missing = [s for s in STAGES_2D + STAGES_3D if s not in stages]
    if missing or frame is None:
        sys.exit(f"could not parse `{' '.join(cmd)}` (missing {missing}):\n{out}")
    s2 = sum(stages[s] for s in STAGES_2D)
    s3 = sum(stages[s] for s in STAGES_3D)
    return s2, s3, s2 + s3, frame


# ---------------------------------------------------------------------------------------- main


def agreement(labels, ref):
    return 100.0 * float(np.mean(np.asarray(labels).reshape(ref.shape) == ref))


def agreement_occupied(labels, ref):
    """Agreement over the voxels the engine's f32 labels call occupied (class != 0)."""
    occ = ref != 0
    same = np.asarray(labels).reshape(ref.shape) == ref
    return 100.0 * float(np.mean(same[occ])) if occ.any() else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dump", required=True)
    ap.add_argument("--onnx", required=True)
    ap.add_argument("--slcf", default="target/release/slcf")
    ap.add_argument("--data", default="../shared/kitti-mini")
    ap.add_argument("--int8-model", default="models/slcf-s.int8.slcf")
    ap.add_argument("--f32-model", default="models/slcf-s.f32.slcf")
    ap.add_argument("--rounds", type=int, default=7, help="interleaved rounds over every configuration")
    ap.add_argument("--iters", type=int, default=3, help="timed peer iterations per round (after 1 warm-up)")
    ap.add_argument("--frames", type=int, default=5, help="`slcf bench --frames` per round, int8 model")
    ap.add_argument("--f32-frames", type=int, default=2, help="the same for the f32 model (0: skip)")
    ap.add_argument("--threads", default="1,2")
    args = ap.parse_args()

    import onnxruntime as ort
    import openvino as ov

    threads = [int(t) for t in args.threads.split(",")]
    ref = load(args.dump, "labels_f1")
    ours_i8 = load(args.dump, "labels_int8_f1")
    f2d, f3d = feeds(args.dump, 1)
    print(f"onnxruntime {ort.__version__}, openvino {ov.__version__}, numpy {np.__version__}")

    # 1. f32 agreement on the real frame.
    r = OrtRunner(args.onnx, "f32", 1, f2d, f3d)
    ort_f32 = agreement(r.run3d(), ref)
    lat = r.run2d()
    print(f"ORT f32 vs slcf f32 labels, frame 1: {ort_f32:.4f}% of {ref.size} L1 voxels")
    for s, v in enumerate(lat):
        e = load(args.dump, f"lat{s + 1}_f1")
        print(f"  lat{s + 1}: max |ORT - slcf| {np.abs(v - e).max():.2e} (max |slcf| {np.abs(e).max():.2f})")
    if ort_f32 < 99.9:
        sys.exit("FAIL: ORT f32 labels agree with the engine on fewer than 99.9% of the voxels")
    del r

    # 2. int8 graphs.
    quantize(args.dump, args.onnx)

    core = ov.Core()
    caps = core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")
    precs_ov = ["f32", "int8"] + (["bf16"] if "BF16" in caps else [])
    if "BF16" not in caps:
        print(f"OpenVINO bf16: not timed, the CPU has no bf16 (capabilities {caps})")
    runners = []
    for t in threads:
        for p in ("f32", "int8"):
            runners.append(OrtRunner(args.onnx, p, t, f2d, f3d))
        for p in precs_ov:
            runners.append(OvRunner(core, args.onnx, p, t, f2d, f3d))
    agree, agree_occ = {}, {}
    for r in runners:
        lab = r.run3d()
        agree[r.name] = agreement(lab, ref)
        agree_occ[r.name] = agreement_occupied(lab, ref)
        r.run2d()
    print(f"slcf int8 vs slcf f32 labels, frame 1: {agreement(ours_i8, ref):.3f}% "
          f"(voxels f32 calls occupied: {agreement_occupied(ours_i8, ref):.2f}%)")
    for r in runners:
        if r.threads == threads[0]:
            extra = f" ({r.int8_convs}/11 3D convs run in int8)" if isinstance(r, OvRunner) and "int8" in r.name else ""
            print(f"{r.name} vs slcf f32 labels, frame 1: {agree[r.name]:.3f}% "
                  f"(occupied: {agree_occ[r.name]:.2f}%){extra}")

    # 3. timing, interleaved rounds. Within a round, per thread count: slcf int8, the int8 peers,
    # the float peers, slcf f32, so that the closest comparisons run seconds apart.
    med = statistics.median
    order = {"int8": 0, "bf16": 1, "f32": 2}
    plan = []
    for t in threads:
        kern = {1: "auto", 2: "two-threads"}.get(t)
        if kern:
            plan.append(("ours", "int8", t, kern, args.int8_model, args.frames))
        group = [r for r in runners if r.threads == t]
        group.sort(key=lambda r: (order[r.name.split()[-1]], not r.name.startswith("OpenVINO")))
        plan += [("peer", r) for r in group]
        if kern and args.f32_frames > 0:
            plan.append(("ours", "f32", t, kern, args.f32_model, args.f32_frames))
    peer_t = {(r.name, r.threads): ([], [], []) for r in runners}
    peer_round = {(r.name, r.threads): [] for r in runners}
    ours_t = {(s[1], s[2]): [] for s in plan if s[0] == "ours"}
    t0 = time.perf_counter()
    for rnd in range(args.rounds):
        for step in plan:
            if step[0] == "ours":
                _, p, t, kern, model, frames = step
                ours_t[(p, t)].append(run_ours(args.slcf, args.data, model, kern, frames))
                continue
            r = step[1]
            r.run2d()
            r.run3d()
            samples = time_peer(r, args.iters)
            for acc, v in zip(peer_t[(r.name, r.threads)], samples):
                acc.extend(v)
            peer_round[(r.name, r.threads)].append(med(samples[2]))
        print(f"round {rnd + 1}/{args.rounds} done ({time.perf_counter() - t0:.0f} s)", flush=True)

    print()
    print(f"Medians in ms ({args.rounds} rounds; peers {args.iters} iterations a round, "
          f"slcf bench {args.frames} int8 / {args.f32_frames} f32 frames a round)")
    print(f"{'configuration':<26}{'thr':>4}{'2D':>10}{'3D':>10}{'net':>10}{'frame':>10}  labels vs slcf f32")
    peer_net = {}
    for r in runners:
        t2, t3, tn = peer_t[(r.name, r.threads)]
        peer_net[(r.name, r.threads)] = med(tn)
        print(f"{r.name:<26}{r.threads:>4}{med(t2):>10.1f}{med(t3):>10.1f}{med(tn):>10.1f}{'-':>10}  {agree[r.name]:.3f}%")
    ours = {}
    for (p, t), runs in ours_t.items():
        s2, s3, sn, fr = (med([x[i] for x in runs]) for i in range(4))
        ours[(p, t)] = (sn, fr)
        kern = "auto" if t == 1 else "two-threads"
        a = "100.000%" if p == "f32" else f"{agreement(ours_i8, ref):.3f}%"
        print(f"{'slcf ' + p + ' (' + kern + ')':<26}{t:>4}{s2:>10.1f}{s3:>10.1f}{sn:>10.1f}{fr:>10.1f}  {a}")
    print("  slcf net = sum of the conv and add stages' medians (the exported graphs); frame = whole")
    print("  frame (adds prep, depth prior, GDP, warp maps). Peer net = 2D run + 3D run.")

    def paired(p, t, peer, which):
        """Median (min, max) over the rounds of ours / peer measured in the same round."""
        o = ours_t.get((p, t))
        if not o:
            return None
        rs = [x[which] / y for x, y in zip(o, peer_round[peer])]
        return med(rs), min(rs), max(rs)

    print()
    print("Ratios ours / peer (below 1: slcf faster), same thread count: ratio of the medians above,")
    print("and [median over rounds of the same-round ratio]")
    print(f"{'peer':<20}{'thr':>4}{'slcf int8 net':>22}{'slcf int8 frame':>22}{'slcf same-prec net':>22}")
    for r in runners:
        key = (r.name, r.threads)
        pn = peer_net[key]
        prec = r.name.split()[-1]
        cells = []
        for p, which in (("int8", 2), ("int8", 3), (prec, 2)):
            o = ours.get((p, r.threads))
            pr = paired(p, r.threads, key, which)
            if o and pr:
                v = o[0] if which == 2 else o[1]
                cells.append(f"{v / pn:>12.2f} [{pr[0]:.2f}]".rjust(22))
            else:
                cells.append(f"{'-':>22}")
        print(f"{r.name:<20}{r.threads:>4}{''.join(cells)}")
    for t in threads:
        key = ("OpenVINO int8", t)
        i8 = ours.get(("int8", t))
        if key in peer_net and i8:
            ovi8 = peer_net[key]
            pm, lo, hi = paired("int8", t, key, 3)
            verdict = "faster" if pm < 1 else "NOT faster"
            print(f"{t} thread(s): slcf int8 whole frame {i8[1]:.1f} ms vs OpenVINO int8 network {ovi8:.1f} ms "
                  f"({i8[1] / ovi8:.2f}x; same-round {pm:.2f}x, {lo:.2f}-{hi:.2f}): slcf {verdict}")

    # The summary lines (ratios of the medians above; below 1: slcf faster).
    print()
    for t in threads:
        for p, peer in (("int8", "OpenVINO int8"), ("f32", "OpenVINO f32")):
            o, pn = ours.get((p, t)), peer_net.get((peer, t))
            if o and pn:
                print(f"ratio {p} frame / {peer} network, {t} thread(s): {o[1] / pn:.2f}")
    one, two = ours.get(("int8", 1)), ours.get(("int8", 2))
    if one and two:
        print(f"speed-up two threads / one, slcf int8 frame: {one[1] / two[1]:.2f}")


if __name__ == "__main__":
    main()
