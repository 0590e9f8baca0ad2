//! Dumps what `tools/pytorch/check.py` needs to check the PyTorch definition of the network
//! against this engine: the real inputs of frames 0 and 1 of a KITTI sequence (image, the dense
//! depth prior the engine computes, the L1 voxel-to-pixel and voxel-depth tables, the warp maps
//! of frame 1) and the f32 engine's logits and labels of both frames, the state carried.
//!
//! ```text
//! cargo run --release -p slcf-tests --example torch_dump -- OUT.safetensors \
//!     [--data ../shared/kitti-mini] [--seq 09] [--model models/slcf-s.f32.slcf]
//! ```
//!
//! One safetensors file (the weights travel separately, through `slcf export`). Tensors, `F` =
//! frame 0 or 1, volumes `[c, x, y, z]`, images `[row, col]`:
//! - `rgb_fF` (U8, `h x w x 3`): the engine's input image (the crop, RGB, HWC);
//! - `depth_fF` (I32, `h x w`): the dense depth prior in 1/256 m (0 = no prior), the engine's
//!   own depth completion of the frame's sparse LiDAR depth;
//! - `voxpix` (I64, L1 voxels): image-space pixel `row * w + col` of each L1 voxel, -1 outside
//!   the FoV; `voxdepth` (I32): the voxel's depth in 1/256 m (both once per sequence);
//! - `warp1_f1`, `warp2_f1` (I64, L1 / L2 voxels): for each voxel of frame 1, the flat index of
//!   the frame-0 voxel it is pulled from, -1 outside the previous volume;
//! - `logits_fF` (F32, `classes x X x Y x Z`) and `labels_fF` (U8, `X x Y x Z`): the engine's.

use std::collections::HashMap;
use std::path::PathBuf;

use safetensors::tensor::{Dtype, TensorView};
use slcf_core::config::Precision;
use slcf_core::depth_prior;
use slcf_core::fov::{self, NO_PIXEL};
use slcf_core::graph::Engine;
use slcf_core::grid::Grid;
use slcf_core::kernels::OUTSIDE;
use slcf_core::plan::arena_len;
use slcf_core::pose::cur_to_prev;
use slcf_core::warp;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::LoadedModel;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// Tensors to write: name, dtype, shape, little-endian bytes.
#[derive(Default)]
struct Out(Vec<(String, Dtype, Vec<usize>, Vec<u8>)>);

impl Out {
    fn add(&mut self, name: &str, dtype: Dtype, shape: &[usize], bytes: Vec<u8>) {
        self.0.push((name.into(), dtype, shape.to_vec(), bytes));
    }
    fn f32(&mut self, name: &str, shape: &[usize], v: &[f32]) {
        self.add(
            name,
            Dtype::F32,
            shape,
            v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        );
    }
    fn i32(&mut self, name: &str, shape: &[usize], v: impl Iterator<Item = i32>) {
        self.add(
            name,
            Dtype::I32,
            shape,
            v.flat_map(i32::to_le_bytes).collect(),
        );
    }
    /// u32 indices with a sentinel, as i64 (the sentinel becomes -1).
    fn index(&mut self, name: &str, v: &[u32], none: u32) {
        let b = v
            .iter()
            .flat_map(|&i| (if i == none { -1i64 } else { i64::from(i) }).to_le_bytes())
            .collect();
        self.add(name, Dtype::I64, &[v.len()], b);
    }
}

fn main() -> Res<()> {
    let mut it = std::env::args().skip(1);
    let (mut out_path, mut data, mut seq_name, mut model_path) = (
        None,
        PathBuf::from("../shared/kitti-mini"),
        "09".to_string(),
        PathBuf::from("models/slcf-s.f32.slcf"),
    );
    while let Some(s) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{s} needs a value"));
        match s.as_str() {
            "--data" => data = val()?.into(),
            "--seq" => seq_name = val()?,
            "--model" => model_path = val()?.into(),
            _ if !s.starts_with("--") && out_path.is_none() => out_path = Some(PathBuf::from(s)),
            _ => return Err(format!("unknown argument {s}").into()),
        }
    }
    let out_path =
        out_path.ok_or("usage: torch_dump OUT.safetensors [--data D] [--seq S] [--model M]")?;
    let loaded = LoadedModel::load(&model_path)?;
    let model = loaded.file();
    let cfg = *model.config();
    if cfg.precision != Precision::F32 {
        return Err(format!("{}: not an f32 model", model_path.display()).into());
    }
    let dataset = Dataset::open(&data)?;
    let seq = SequenceInputs::open(&dataset, &seq_name)?;
    let img = cfg.image();
    let g1 = cfg.grid(0);
    let grids = [0, 1].map(|l| Grid::new(cfg.grid_scale(l)));
    let [grid1, grid2] = grids;
    let (grid1, grid2) = (
        grid1.map_err(|e| format!("{e:?}"))?,
        grid2.map_err(|e| format!("{e:?}"))?,
    );
    let mut out = Out::default();

    // The L1 tables (once per sequence), checked against the engine's own.
    let (mut pix, mut vdepth) = (vec![0u32; grid1.len()], vec![0u16; grid1.len()]);
    fov::voxel_pixel_table(
        &seq.camera,
        &grid1,
        usize::from(cfg.img_div),
        &mut pix,
        &mut vdepth,
    )
    .map_err(|e| format!("{e:?}"))?;
    out.index("voxpix", &pix, NO_PIXEL);
    out.i32(
        "voxdepth",
        &[grid1.len()],
        vdepth.iter().map(|&d| i32::from(d)),
    );

    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut eng = Engine::new(model, &mut arena, &seq.camera).map_err(|e| format!("{e:?}"))?;
    if eng.voxel_pixels() != pix.as_slice() {
        return Err("the voxel-pixel table differs from the engine's".into());
    }
    let classes = usize::from(cfg.classes);
    let mut logits = vec![0f32; classes * g1.len()];
    let mut poses = Vec::new();
    for f in 0..2u32 {
        let fd = seq.load(&cfg, f)?;
        let (mut dense, mut scratch) = (vec![0u16; img.len()], vec![0u16; img.len()]);
        depth_prior::complete(&fd.sparse_depth, img.w, img.h, &mut dense, &mut scratch)
            .map_err(|e| format!("{e:?}"))?;
        out.add(
            &format!("rgb_f{f}"),
            Dtype::U8,
            &[img.h, img.w, 3],
            fd.image.clone(),
        );
        out.i32(
            &format!("depth_f{f}"),
            &[img.h, img.w],
            dense.iter().map(|&d| i32::from(d)),
        );
        let labels = eng
            .step(&fd.inputs(f == 0))
            .map_err(|e| format!("{e:?}"))?
            .to_vec();
        eng.logits_f32(&mut logits).map_err(|e| format!("{e:?}"))?;
        out.f32(
            &format!("logits_f{f}"),
            &[classes, g1.x, g1.y, g1.z],
            &logits,
        );
        out.add(
            &format!("labels_f{f}"),
            Dtype::U8,
            &[g1.x, g1.y, g1.z],
            labels,
        );
        poses.push(fd.pose);
        println!("frame {f}: state {:?}", eng.last_state_start());
    }
    let rel = cur_to_prev(&poses[0], &poses[1]);
    for (level, grid) in [(1, &grid1), (2, &grid2)] {
        let mut map = vec![0u32; grid.len()];
        let inside = warp::warp_map(grid, &rel, &mut map).map_err(|e| format!("{e:?}"))?;
        println!(
            "warp L{level}: {inside} of {} voxels inside the previous grid",
            grid.len()
        );
        out.index(&format!("warp{level}_f1"), &map, OUTSIDE);
    }

    let views = out
        .0
        .iter()
        .map(|(n, d, s, b)| Ok((n.clone(), TensorView::new(*d, s.clone(), b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()?;
    let meta = HashMap::from([
        ("seq".to_string(), seq_name),
        ("model".to_string(), model_path.display().to_string()),
    ]);
    std::fs::write(&out_path, safetensors::serialize(views, Some(meta))?)?;
    println!("wrote {}", out_path.display());
    Ok(())
}
