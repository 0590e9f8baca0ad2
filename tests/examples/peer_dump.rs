//! Dumps what the peer benchmark (`tools/peer-bench/`) needs to rebuild SLCF-S in ONNX and check
//! it against this engine: every layer's f32 weights and biases (engine layout), and the real
//! inputs, intermediate tensors and labels of frames 0 and 1 of a KITTI sequence, as `.npy`.
//!
//! ```text
//! cargo run --release -p slcf-tests --example peer_dump -- OUT_DIR \
//!     [--data ../shared/kitti-mini] [--seq 09] [--f32 models/slcf-s.f32.slcf] \
//!     [--int8 models/slcf-s.int8.slcf]
//! ```
//!
//! Layouts (those of the reference kernels, `core/src/kernels/reference_f32.rs`): 2D activations
//! `[c][row][col]`, volumes `[c][x][y][z]`, conv weights `[cout][cin][kh][kw]` /
//! `[cout][cin][kx][ky][kz]`; every array gets a leading batch axis of 1 where it is a network
//! tensor, so that it is directly an ONNX NCHW / NCDHW input.
//!
//! Files (`F` = frame 0 or 1):
//! - `w_<layer>.npy`, `b_<layer>.npy`: weights and biases of the 18 convs (`c0` .. `cls`).
//! - `img_fF.npy`: the 2D encoder input, `(rgb - 128) / 128`, `1 x 3 x 370 x 1220`.
//! - `lat1_f1.npy` .. `lat3_f1.npy`: the lateral outputs of frame 1 (2D export check).
//! - `g_fF.npy`: the GDP output G (`1 x 8 x 128 x 128 x 16`).
//! - `h1in_fF.npy`, `h2in_fF.npy`: the second (hidden) input of the fusions `f1`/`f2` as they
//!   receive it: frame 0 the learned initial state, frame 1 the previous frame's h1/h2 pulled
//!   through the warp map (`OUTSIDE` voxels zero), which the engine gathers on the fly and never
//!   stores; rebuilt here from `Engine::hidden_bytes` and `warp::warp_map` with the engine's pose
//!   arithmetic, and checked against the engine's own `f2`/`f1` outputs.
//! - `h2_f1.npy`, `h1_f1.npy`: the new hidden states of frame 1 (3D export check).
//! - `labels_f1.npy` (u8, `128 x 128 x 16`): f32 engine labels of frame 1; `logits_f1.npy` its
//!   class logits; `labels_int8_f1.npy`: the int8 engine's labels of frame 1 (same state carry).

use std::path::{Path, PathBuf};

use slcf_core::config::{Config, LayerId, Precision, LAYERS};
use slcf_core::graph::{ActView, Engine, Probe};
use slcf_core::grid::Grid;
use slcf_core::kernels::{reference_f32, ConvF32, FusionInput, FusionShape, OUTSIDE};
use slcf_core::model::ActId;
use slcf_core::plan::arena_len;
use slcf_core::pose::cur_to_prev;
use slcf_core::warp;
use slcf_host::frames::{FrameData, SequenceInputs};
use slcf_host::kitti::Dataset;
use slcf_host::model_io::LoadedModel;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// Element types written to `.npy`.
trait NpyElem: bytemuck::Pod {
    const DESCR: &'static str;
}
impl NpyElem for f32 {
    const DESCR: &'static str = "<f4";
}
impl NpyElem for u8 {
    const DESCR: &'static str = "|u1";
}

/// Writes a C-order `.npy` (format 1.0) by hand: magic, header dict padded to 64, raw data.
fn write_npy<T: NpyElem>(dir: &Path, name: &str, shape: &[usize], data: &[T]) -> Res<()> {
    let n: usize = shape.iter().product();
    if n != data.len() {
        return Err(format!(
            "{name}: shape {shape:?} holds {n} values, got {}",
            data.len()
        )
        .into());
    }
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_s = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape_s}, }}",
        T::DESCR
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + std::mem::size_of_val(data));
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&u16::try_from(header.len())?.to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(bytemuck::cast_slice(data));
    std::fs::write(dir.join(format!("{name}.npy")), out)?;
    Ok(())
}

/// Copies the f32 activations the dump needs, in report order.
#[derive(Default)]
struct Capture {
    acts: Vec<(ActId, Vec<f32>)>,
}

impl Probe for Capture {
    fn act(&mut self, id: ActId, view: ActView<'_>) {
        if let ActView::F32(v) = view {
            if matches!(
                id,
                ActId::Img | ActId::Lat | ActId::Gdp | ActId::H1 | ActId::H2
            ) {
                self.acts.push((id, v.to_vec()));
            }
        }
    }
}

impl Capture {
    /// The `nth` (0-based) report of `id`.
    fn get(&self, id: ActId, nth: usize) -> Res<&[f32]> {
        self.acts
            .iter()
            .filter(|(i, _)| *i == id)
            .nth(nth)
            .map(|(_, v)| v.as_slice())
            .ok_or_else(|| format!("probe saw no report {nth} of {id:?}").into())
    }
}

fn vol_shape(cfg: &Config, level: usize, c: usize) -> [usize; 5] {
    let g = cfg.grid(level);
    [1, c, g.x, g.y, g.z]
}

/// `src` (`[c][n]`) pulled through a warp map; `OUTSIDE` gives 0, as in the fusion gather.
fn gather(src: &[f32], map: &[u32], c: usize) -> Vec<f32> {
    let n = map.len();
    let mut out = vec![0.0f32; c * n];
    for ch in 0..c {
        let s = &src[ch * n..(ch + 1) * n];
        for (o, &m) in out[ch * n..(ch + 1) * n].iter_mut().zip(map) {
            if m != OUTSIDE {
                *o = s[m as usize];
            }
        }
    }
    out
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

struct Args {
    out: PathBuf,
    data: PathBuf,
    seq: String,
    f32_model: PathBuf,
    int8_model: PathBuf,
}

fn parse_args() -> Res<Args> {
    let mut it = std::env::args().skip(1);
    let mut a = Args {
        out: PathBuf::new(),
        data: PathBuf::from("../shared/kitti-mini"),
        seq: "09".into(),
        f32_model: PathBuf::from("models/slcf-s.f32.slcf"),
        int8_model: PathBuf::from("models/slcf-s.int8.slcf"),
    };
    let mut out = None;
    while let Some(s) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{s} needs a value"));
        match s.as_str() {
            "--data" => a.data = val()?.into(),
            "--seq" => a.seq = val()?,
            "--f32" => a.f32_model = val()?.into(),
            "--int8" => a.int8_model = val()?.into(),
            _ if !s.starts_with("--") && out.is_none() => out = Some(PathBuf::from(s)),
            _ => return Err(format!("unknown argument {s}").into()),
        }
    }
    a.out = out.ok_or("usage: peer_dump OUT_DIR [--data D] [--seq S] [--f32 M] [--int8 M]")?;
    Ok(a)
}

fn main() -> Res<()> {
    let args = parse_args()?;
    let out = args.out.as_path();
    std::fs::create_dir_all(out)?;
    let loaded = LoadedModel::load(&args.f32_model)?;
    let model = loaded.file();
    let cfg = *model.config();
    if cfg.precision != Precision::F32 {
        return Err(format!("{}: not an f32 model", args.f32_model.display()).into());
    }
    // Weights and biases, engine layout with the kernel axes spelled out.
    for layer in LAYERS {
        let s = cfg.conv(layer);
        let mut shape = vec![s.cout, s.cin];
        shape.extend(std::iter::repeat_n(s.k, usize::from(s.dims)));
        write_npy(
            out,
            &format!("w_{}", layer.name()),
            &shape,
            model.weights_f32(layer),
        )?;
        write_npy(
            out,
            &format!("b_{}", layer.name()),
            &[s.cout],
            model.bias_f32(layer),
        )?;
    }

    let data = Dataset::open(&args.data)?;
    let seq = SequenceInputs::open(&data, &args.seq)?;
    let frames: Vec<FrameData> = [0u32, 1]
        .iter()
        .map(|&f| seq.load(&cfg, f))
        .collect::<Result<_, _>>()?;
    let img = cfg.image();
    let [c0, c1] = [0, 1].map(|l| usize::from(cfg.ch[l]));

    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut eng = Engine::new(model, &mut arena, &seq.camera).map_err(|e| format!("{e:?}"))?;

    // Frame 0 (sequence start): the fusions see the learned initial state.
    let mut p0 = Capture::default();
    eng.step_probed(&frames[0].inputs(true), &mut p0)
        .map_err(|e| format!("{e:?}"))?;
    write_npy(out, "img_f0", &[1, 3, img.h, img.w], p0.get(ActId::Img, 0)?)?;
    write_npy(out, "g_f0", &vol_shape(&cfg, 0, c0), p0.get(ActId::Gdp, 0)?)?;
    for (level, c, name) in [(0, c0, "h1in_f0"), (1, c1, "h2in_f0")] {
        let init = model.init_f32(level);
        let n = cfg.grid(level).len();
        let dense: Vec<f32> = if init.len() == c {
            init.iter()
                .flat_map(|&v| std::iter::repeat_n(v, n))
                .collect()
        } else {
            init.to_vec()
        };
        write_npy(out, name, &vol_shape(&cfg, level, c), &dense)?;
    }
    let prev: [Vec<f32>; 2] = [0, 1].map(|l| {
        eng.hidden_bytes(l)
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    });

    // Frame 1: state carried; rebuild the warped previous states the fusions gather.
    let rel = cur_to_prev(&frames[0].pose, &frames[1].pose);
    let mut warped = Vec::new();
    for (level, c) in [(0, c0), (1, c1)] {
        let grid = Grid::new(cfg.grid_scale(level)).map_err(|e| format!("{e:?}"))?;
        let mut map = vec![0u32; grid.len()];
        let inside = warp::warp_map(&grid, &rel, &mut map).map_err(|e| format!("{e:?}"))?;
        println!(
            "warp L{}: {inside} of {} voxels inside the previous grid",
            level + 1,
            grid.len()
        );
        warped.push(gather(&prev[level], &map, c));
    }
    let mut p1 = Capture::default();
    let labels = eng
        .step_probed(&frames[1].inputs(false), &mut p1)
        .map_err(|e| format!("{e:?}"))?
        .to_vec();
    write_npy(out, "img_f1", &[1, 3, img.h, img.w], p1.get(ActId::Img, 0)?)?;
    for s in 0..3 {
        let d = cfg.lateral_dims(s);
        let shape = [1, usize::from(cfg.lat), d.h, d.w];
        write_npy(
            out,
            &format!("lat{}_f1", s + 1),
            &shape,
            p1.get(ActId::Lat, s)?,
        )?;
    }
    write_npy(out, "g_f1", &vol_shape(&cfg, 0, c0), p1.get(ActId::Gdp, 0)?)?;
    write_npy(out, "h1in_f1", &vol_shape(&cfg, 0, c0), &warped[0])?;
    write_npy(out, "h2in_f1", &vol_shape(&cfg, 1, c1), &warped[1])?;
    // Reports of H2/H1: first the add result (the fusion's first input), then the new state.
    for (level, c, act, layer, name) in [
        (1, c1, ActId::H2, LayerId::F2, "h2_f1"),
        (0, c0, ActId::H1, LayerId::F1, "h1_f1"),
    ] {
        let (added, new) = (p1.get(act, 0)?, p1.get(act, 1)?);
        write_npy(out, name, &vol_shape(&cfg, level, c), new)?;
        // Check the rebuilt warped state: the reference fusion over it reproduces the engine.
        let n = cfg.grid(level).len();
        let shape = FusionShape::new(c, c, c, n).map_err(|e| format!("{e:?}"))?;
        let mut check = vec![0.0f32; c * n];
        reference_f32::fusion1x1(
            &shape,
            added,
            FusionInput::Dense(&warped[level]),
            &ConvF32 {
                weights: model.weights_f32(layer),
                bias: model.bias_f32(layer),
                relu: true,
            },
            &mut check,
        )
        .map_err(|e| format!("{e:?}"))?;
        let d = max_abs_diff(&check, new);
        let peak = new.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        println!(
            "{}: fusion over the dumped warped state vs engine: max |diff| {d:.3e} (peak {peak:.3})",
            layer.name()
        );
        if d > 1e-4 * peak.max(1.0) {
            return Err(format!("{}: rebuilt warped state does not match", layer.name()).into());
        }
    }
    let g0 = cfg.grid(0);
    write_npy(out, "labels_f1", &[g0.x, g0.y, g0.z], &labels)?;
    let mut logits = vec![0.0f32; usize::from(cfg.classes) * g0.len()];
    eng.logits_f32(&mut logits).map_err(|e| format!("{e:?}"))?;
    write_npy(
        out,
        "logits_f1",
        &vol_shape(&cfg, 0, usize::from(cfg.classes)),
        &logits,
    )?;

    // The int8 engine on the same two frames (its labels, for the int8 peers' agreement).
    let qloaded = LoadedModel::load(&args.int8_model)?;
    let qmodel = qloaded.file();
    let mut qarena = vec![0u8; arena_len(qmodel.config())];
    let mut qeng = Engine::new(qmodel, &mut qarena, &seq.camera).map_err(|e| format!("{e:?}"))?;
    qeng.step(&frames[0].inputs(true))
        .map_err(|e| format!("{e:?}"))?;
    let qlabels = qeng
        .step(&frames[1].inputs(false))
        .map_err(|e| format!("{e:?}"))?;
    let agree = qlabels.iter().zip(&labels).filter(|(a, b)| a == b).count();
    println!(
        "int8 vs f32 engine labels, frame 1: {:.3}% of {} L1 voxels",
        100.0 * agree as f64 / labels.len() as f64,
        labels.len()
    );
    write_npy(out, "labels_int8_f1", &[g0.x, g0.y, g0.z], qlabels)?;
    println!("wrote {}", out.display());
    Ok(())
}
